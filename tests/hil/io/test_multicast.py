"""python-can's udp_multicast as hil opens it (hil/io/multicast.py): a group and port per user
unless given, a bus that does not receive its own frames back, and a candump log that names the
group. Each test that opens a bus takes a port no other socket holds (parallel runs never mix)."""

from __future__ import annotations

import ipaddress
import socket

import can
import pytest

from hil.errors import BusError
from hil.io import multicast
from hil.io.bus import SafeWriter, _what_to_do, open_bus, resolve_bus_config


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as s:
        s.bind(("::", 0))
        return s.getsockname()[1]


def test_each_user_has_an_interface_local_group_and_a_port_of_their_own():
    assert multicast.user_group_port(1000) == ("ff11::4849:0:3e8", 21000)
    assert multicast.user_group_port(0) == ("ff11::4849:0:0", 20000)
    assert multicast.user_group_port(70000) == ("ff11::4849:1:1170", 20000)  # 10000 apart: one port
    uids = range(0, 10000, 7)
    pairs = [multicast.user_group_port(uid) for uid in uids]
    assert len({port for _, port in pairs}) == len({group for group, _ in pairs}) == len(uids)
    for group, port in pairs:
        address = ipaddress.IPv6Address(group)
        assert address.is_multicast and address.packed[1] & 0x0F == 1  # scope 1: interface-local
        assert 20000 <= port < 30000  # below Linux's ephemeral ports
    with pytest.raises(ValueError):
        multicast.user_group_port(-1)


def test_without_a_channel_or_port_the_user_s_are_taken_and_a_given_one_wins(monkeypatch):
    monkeypatch.setattr(multicast, "current_uid", lambda: 1000)
    for name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_CONFIG"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setattr(can.util, "CONFIG_FILES", [])  # no ~/.canrc of the machine's
    default = resolve_bus_config("udp_multicast", None)
    assert (default["channel"], default["port"]) == ("ff11::4849:0:3e8", 21000)
    given = resolve_bus_config("udp_multicast", "239.255.7.7")
    assert (given["channel"], given["port"]) == ("239.255.7.7", 21000)
    given = resolve_bus_config("udp_multicast", None, port=45000)
    assert (given["channel"], given["port"]) == ("ff11::4849:0:3e8", 45000)
    monkeypatch.setenv("CAN_CHANNEL", "ff11::99")
    assert resolve_bus_config("udp_multicast", None)["channel"] == "ff11::99"
    monkeypatch.setenv("CAN_CONFIG", '{"port": "45001"}')  # a config file's text: python-can's number
    assert resolve_bus_config("udp_multicast", None)["port"] == 45001
    with pytest.raises(BusError, match="Port config must be a number"):
        resolve_bus_config("udp_multicast", None, port="forty")


def test_a_bus_drops_its_own_frames_looped_back_and_its_peers_get_them_on_the_group():
    config = {"interface": "udp_multicast", "channel": "ff11::4849:ffff:1", "port": free_udp_port()}
    sent = can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False)
    with (
        open_bus(config) as sender,
        open_bus(config) as peer,
        can.Bus(**config) as plain,  # python-can's own
    ):
        sender.send(sent)
        got = peer.recv(2.0)
        assert got is not None and bytes(got.data) == b"\x01\x02" and got.channel == config["channel"]
        assert plain.recv(2.0) is not None  # python-can's own bus, which does receive its own...
        assert sender.recv(0.3) is None  # ...where ours does not
        assert peer.recv(0.1) is None  # and a peer gets it once
        assert sent.channel is None  # the caller's frame is left as it was


def test_a_candump_log_names_the_group_and_a_blf_records_its_default_channel(tmp_path):
    group = "ff11::4849:0:3e8"
    for suffix, expected in ((".log", group), (".blf", 0)):
        path = tmp_path / f"capture{suffix}"
        with SafeWriter(path) as writer:
            writer.on_message_received(
                can.Message(timestamp=1.0, arbitration_id=0x10, data=b"\x01", channel=group)
            )
        with can.LogReader(path) as reader:
            assert [m.channel for m in reader] == [expected]


def test_a_machine_with_no_multicast_interface_is_told_what_to_do():
    exc = can.CanInitializationError("could not create or configure socket")
    exc.__cause__ = OSError(19, "No such device")
    said = _what_to_do({"interface": "udp_multicast"}, exc)
    assert said.count(";") == 1 and "no network interface here carries multicast" in said
    assert said.endswith("use -i virtual within one process")
