"""A soak injects faults only on a bus no real drive can hear (rtctl.tools.soak.busguard)."""
import socket
import threading

import can
import pytest

from rtctl.model.errors import ConfigError
from rtctl.tools.soak.busguard import check_bus_for_emulation, is_virtual_netdev

GROUP = "ff01::7279:6374:7f"       # interface-local: nothing leaves the machine


def free_port() -> int:
    with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as s:
        s.bind(("::1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("bus", [{"interface": "socketcan", "channel": "can0"},
                                 {"interface": "pcan", "channel": "PCAN_USBBUS1"},
                                 {"interface": "kvaser", "channel": 0}])
def test_a_bus_that_may_reach_real_drives_is_refused_naming_the_key(bus):
    with pytest.raises(ConfigError, match=r"^driver\.bus: .*may reach real drives"):
        check_bus_for_emulation(bus, "driver.bus")


def test_a_virtual_network_device_counts_as_no_hardware():
    assert is_virtual_netdev("lo")
    assert not is_virtual_netdev("can0-not-here")
    assert not is_virtual_netdev("../lo")


def test_a_quiet_interface_local_bus_is_accepted():
    check_bus_for_emulation({"interface": "udp_multicast", "channel": GROUP, "port": free_port()}, "driver.bus",
                            listen_s=0.3)


def test_a_bus_where_another_node_talks_is_refused_naming_its_frames():
    bus = {"interface": "udp_multicast", "channel": GROUP, "port": free_port()}
    stop = threading.Event()

    def drive_heartbeat():                  # a real drive's heartbeat, node 1, Operational
        with can.Bus(**bus) as other:
            while not stop.is_set():
                other.send(can.Message(arbitration_id=0x701, data=[0x05], is_extended_id=False))
                stop.wait(0.02)

    talker = threading.Thread(target=drive_heartbeat, daemon=True)
    talker.start()
    try:
        with pytest.raises(ConfigError, match=r"other nodes talk on this bus .*0x701"):
            check_bus_for_emulation(bus, "driver.bus", listen_s=0.5)
    finally:
        stop.set()
        talker.join(2.0)
