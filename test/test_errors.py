"""The package's exception classes share one base class, vmpc_ros.errors.VmpcError, and keep the
built-in base each had (callers catch ValueError / RuntimeError / Exception)."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import vmpc_ros
from vmpc_ros.errors import VmpcError

# the built-in class each exception stands for (a new exception class fails here until it is
# listed, with its base)
EXPECTED = {
    "vmpc_ros.bags.analysis.AnalysisError": ValueError,
    "vmpc_ros.bags.reader.BagError": Exception,
    "vmpc_ros.bags.reader.MetadataMismatch": Exception,
    "vmpc_ros.bags.rerun.RerunError": ValueError,
    "vmpc_ros.can.codec.DbcError": ValueError,
    "vmpc_ros.can.codec.FrameError": ValueError,
    "vmpc_ros.conventions.MessageError": ValueError,
    "vmpc_ros.core.params.ConfigError": ValueError,
    "vmpc_ros.core.osqp_engine.OsqpEngineError": RuntimeError,
    "vmpc_ros.core.qp_engines.QpEngineError": RuntimeError,
    "vmpc_ros.core.path.PathError": ValueError,
    "vmpc_ros.evaluation.cluster.ClusterError": RuntimeError,
    "vmpc_ros.identification.actuator.ExcitationError": ValueError,
    "vmpc_ros.identification.actuator.IdentificationError": ValueError,
    "vmpc_ros.loop.prepared_path.PathRefused": ValueError,
    "vmpc_ros.maps.reference.RoadError": ValueError,
    "vmpc_ros.maps.route.MapError": ValueError,
    "vmpc_ros.nodes.chassis_sim.SetupError": RuntimeError,
    "vmpc_ros.ros.cdr.CdrError": ValueError,
    "vmpc_ros.ros.lifecycle_client.LifecycleError": RuntimeError,
    "vmpc_ros.ros.parameters.ParameterError": ValueError,
    "vmpc_ros.ros.parameters.ParamsFileError": ValueError,
    "vmpc_ros.sim.scenarios.ScenarioError": ValueError,
    "vmpc_ros.tools.bringup.GraphError": RuntimeError,
}
# not errors: a signal's way out of a tool's writing (tools/output.py), a BaseException on
# purpose; a lifecycle client's wait ended by its caller (ros/lifecycle_client.py)
NOT_ERRORS = {"vmpc_ros.tools.output._Terminated", "vmpc_ros.errors.VmpcError",
              "vmpc_ros.ros.lifecycle_client.Interrupted"}


def _exception_classes() -> dict[str, type]:
    found = {}
    for info in pkgutil.walk_packages(vmpc_ros.__path__, "vmpc_ros."):
        module = importlib.import_module(info.name)
        for _, cls in inspect.getmembers(module, inspect.isclass):
            if issubclass(cls, BaseException) and cls.__module__ == info.name:
                found[f"{cls.__module__}.{cls.__qualname__}"] = cls
    return found


def test_every_exception_class_has_the_common_base_and_its_builtin_base():
    found = _exception_classes()
    assert set(found) - NOT_ERRORS == set(EXPECTED)
    for name, builtin in EXPECTED.items():
        cls = found[name]
        assert issubclass(cls, VmpcError), name
        assert issubclass(cls, builtin), name
    # the bag errors are not ValueErrors (a damaged file is not bad input), nor the set-up ones
    assert not issubclass(found["vmpc_ros.bags.reader.BagError"], ValueError)
    assert not issubclass(found["vmpc_ros.evaluation.cluster.ClusterError"], ValueError)


def test_an_error_keeps_its_message():
    from vmpc_ros.core.params import ConfigError
    try:
        raise ConfigError("f.yaml: mass = 0 is out of range (1, 100000] kg")
    except ValueError as exc:  # an existing caller's except clause
        assert str(exc) == "f.yaml: mass = 0 is out of range (1, 100000] kg"
        assert isinstance(exc, VmpcError)
