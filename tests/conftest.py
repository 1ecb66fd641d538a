"""Shared fixtures: the reference robots of config/robots/*.yaml (reference.md, section 2)."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from rtctl.config import load_robot
from rtctl.robot import Robot

ROBOTS = Path(__file__).resolve().parents[1] / "config" / "robots"


def _arm_a() -> Robot:
    return load_robot(ROBOTS / "arm_a.yaml")


def _pelican() -> Robot:
    return load_robot(ROBOTS / "pelican.yaml")


def _three_link() -> Robot:
    return load_robot(ROBOTS / "three_link.yaml")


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
