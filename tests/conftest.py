"""Shared plant-test fixtures: the reference robots, built in Python with the
values of config/robots/*.yaml (reference.md, section 2)."""
from __future__ import annotations

import dataclasses

import pytest

from rtctl.robot import Link, Robot


def _arm_a() -> Robot:
    return Robot(name="arm_a", gravity=9.81, links=(
        Link(name="shoulder", length=0.45, com=0.091, mass=23.902, inertia=1.266, viscous=2.288,
             coulomb=7.17, torque_limit=150.0, encoder_counts=1024000),
        Link(name="elbow", length=0.45, com=0.048, mass=3.880, inertia=0.093, viscous=0.175,
             coulomb=1.734, torque_limit=15.0, encoder_counts=655300)))


def _pelican() -> Robot:
    return Robot(name="pelican", gravity=9.81, links=(
        Link(name="shoulder", length=0.26, com=0.0983, mass=6.5225, inertia=0.1213,
             torque_limit=150.0, encoder_counts=1024000),
        Link(name="elbow", length=0.26, com=0.0229, mass=2.0458, inertia=0.0116,
             torque_limit=15.0, encoder_counts=655300)))


def _three_link() -> Robot:
    arm_a = _arm_a()
    wrist = Link(name="wrist", length=0.20, com=0.080, mass=1.000, inertia=0.004, viscous=0.050,
                 coulomb=0.300, torque_limit=5.0, encoder_counts=655300)
    return dataclasses.replace(arm_a, name="three_link", links=arm_a.links + (wrist,))


def _without_friction(robot: Robot) -> Robot:
    """The same robot with viscous and Coulomb friction set to zero."""
    links = tuple(dataclasses.replace(lk, viscous=0.0, coulomb=0.0) for lk in robot.links)
    return dataclasses.replace(robot, links=links)


@pytest.fixture(scope="session")
def arm_a() -> Robot:
    return _arm_a()


@pytest.fixture(scope="session")
def arm_a_frictionless() -> Robot:
    return _without_friction(_arm_a())


@pytest.fixture(scope="session")
def pelican() -> Robot:
    return _pelican()


@pytest.fixture(scope="session")
def three_link() -> Robot:
    return _three_link()
