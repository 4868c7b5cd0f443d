"""Fixtures for the SocketCAN tests (test/vcan), which run only under `make test-vcan`.

scripts/vcan/run-tests puts pytest in a network namespace of its own (scripts/run-isolated)
with the CAN interface in it: a vcan it created there, a moved-in real interface, or either of
these inside a qemu VM when this kernel has no CAN. The interface name comes from VCAN_IFACE
(default vcan0). A missing interface fails the tests, it does not skip them: if they run, the
interface is meant to be there.
"""

from __future__ import annotations

import os
import socket

import pytest

from vcan.raw_socket import RawCanSocket

HOW_TO_RUN = ("the SocketCAN tests run under `make test-vcan` (scripts/vcan/run-tests), which "
              "provides the interface")


@pytest.fixture(scope="session")
def can_interface() -> str:
    """The CAN interface's name (VCAN_IFACE, default vcan0); fails if it is not usable here."""
    name = os.environ.get("VCAN_IFACE", "vcan0")
    if not hasattr(socket, "AF_CAN"):
        pytest.fail(f"this Python has no socket.AF_CAN; {HOW_TO_RUN}", pytrace=False)
    try:
        socket.if_nametoindex(name)
    except OSError:
        pytest.fail(f"CAN interface {name!r} not found in this network namespace; {HOW_TO_RUN}",
                    pytrace=False)
    try:
        RawCanSocket(name).close()
    except OSError as exc:
        pytest.fail(f"cannot open a raw CAN socket on {name!r} ({exc}); {HOW_TO_RUN}",
                    pytrace=False)
    return name


@pytest.fixture
def raw_can(can_interface):
    """A factory of raw CAN sockets on the interface (read independently of python-can):
    `raw_can()` sees every frame, `raw_can([exact_id_filter(0x123)])` only those ids. A socket
    is bound before the factory returns, so it sees every frame sent afterwards."""
    opened: list[RawCanSocket] = []

    def open_socket(filters: list[tuple[int, int]] | None = None) -> RawCanSocket:
        s = RawCanSocket(can_interface, filters)
        opened.append(s)
        return s

    yield open_socket
    for s in opened:
        s.close()


def pytest_runtest_logreport(report):
    """A failure's report at once, not only in the summary: a VM killed at VCAN_VM_TIMEOUT
    never prints the summary, and in the emulated guest it comes minutes later."""
    if report.failed:
        print(f"\n{report.nodeid} ({report.when}) FAILED:\n{report.longreprtext[-4000:]}",
              flush=True)
