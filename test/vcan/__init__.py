"""SocketCAN tests: run by `make test-vcan` (scripts/vcan/run-tests) against a real CAN interface.

A package, so that its modules are imported as `vcan.<name>` and cannot clash with test modules
of the same name in test/.
"""
