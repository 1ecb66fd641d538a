"""Shared fixtures: the reference robots of config/robots/*.yaml (docs/plant.md),
and the guard that keeps every test's CAN traffic on this machine."""
from __future__ import annotations

import os
import sys
from pathlib import Path

# The installed rtctl, not the checkout's folder of that name: `python -m pytest` puts the working
# directory first on sys.path, and there rtctl/ lacks rtctl.drivers (installed from drivers/).
_REPO = Path(__file__).resolve().parents[1]
sys.path[:] = [p for p in sys.path if Path(p or os.getcwd()).resolve() != _REPO]

import pytest  # noqa: E402
from can.interfaces.udp_multicast import UdpMulticastBus  # noqa: E402

from rtctl.model.robot import Robot  # noqa: E402
from support import arm_a_robot, check_local_channel, pelican_robot, three_link_robot, without_friction  # noqa: E402


@pytest.fixture(autouse=True, scope="session")
def can_traffic_stays_on_this_machine():
    """Every udp_multicast bus a test opens in this process must be on an interface-local group
    (support.check_local_channel says why); a bus on any other group fails its test."""
    original = UdpMulticastBus.__init__

    def guarded(self, channel=UdpMulticastBus.DEFAULT_GROUP_IPv6, *args, **kwargs):
        check_local_channel(channel)
        original(self, channel, *args, **kwargs)
    UdpMulticastBus.__init__ = guarded
    yield
    UdpMulticastBus.__init__ = original


@pytest.fixture(scope="session")
def arm_a() -> Robot:
    return arm_a_robot()


@pytest.fixture(scope="session")
def arm_a_frictionless() -> Robot:
    return without_friction(arm_a_robot())


@pytest.fixture(scope="session")
def pelican() -> Robot:
    return pelican_robot()


@pytest.fixture(scope="session")
def three_link() -> Robot:
    return three_link_robot()
