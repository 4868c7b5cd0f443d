"""path_server: publishes the reference path (a built-in road or a CSV file), latched.

Publications (vmpc_ros.ros.interfaces):
- `path` (nav_msgs/Path) and `path_profile` (sensor_msgs/PointCloud2: x, y, s, curvature,
  speed per pose), both QOS_LATCHED (reliable, transient local, depth 1), built by
  `path_to_msgs` with the same header.stamp: the node clock's time when the road was loaded
  (sim time with use_sim_time:=true). A late subscriber gets the last pair. With
  `publish_period` > 0 the same pair (same stamp: it is the same path) is published again every
  period, for consumers that do not use transient local durability.
- `diagnostics` (diagnostic_msgs/DiagnosticArray), one status `<node>: road`, on every load
  attempt and then every `diagnostics_period` s: OK with the road, point count, length and
  speed source; ERROR with the reason when a road is refused (the status of the refusal
  itself, and every periodic one while no path is published); WARN with that reason on the
  periodic statuses while an older good path is still published.

Parameters (units in config/path_server.yaml):
- `road`: `double_lane` or `highway` (vmpc_ros.sim.scenarios), or the path of a CSV file
  (header row; x, y in m; optional kappa in 1/m and v in m/s).
- `speed` (m/s): the reference speed. speed > 0: that constant speed everywhere, even if the
  road has a v column. speed = 0: from the road: the CSV's v column, or for a built-in road
  the paper's first test speed (double_lane 15 km/h, highway 100 km/h); a CSV road without a
  v column is then refused (set speed > 0).
- `max_abs_curvature` (1/m), `min_points`: checked on every road (ReferencePath.from_points),
  on top of the CSV reader's own checks (at least 3 points, no repeated point, |kappa| <= 1 1/m).
- `frame_id` (`map`), `publish_period` (s, 0 = latched only), `diagnostics_period` (s).

Validation and refusal: a road that fails (unknown name, unreadable or malformed CSV, too few
points, repeated points, curvature beyond the bound: ScenarioError / PathError messages) is
refused with its reason in the log and an ERROR diagnostic; the last good path stays published.
A live parameter change (parameter service) is applied only if the resulting road loads: else
the set is rejected (SetParametersResult successful=False, reason = the message) and the old
parameters and path stay. Setting `road` to its current value reloads the file. At start-up a
bad road is logged and reported, nothing is published and the node stays up, so that a later
parameter set can fix it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Path
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2

from vmpc_ros.core.path import PathError, ReferencePath
from vmpc_ros.ros.interfaces import (MAP_FRAME, QOS_DEFAULT, QOS_LATCHED, TOPIC_DIAGNOSTICS,
                                     TOPIC_PATH, TOPIC_PATH_PROFILE, path_to_msgs)
from vmpc_ros.ros.main import run
from vmpc_ros.ros.parameters import Param, declare_all, validator
from vmpc_ros.sim import scenarios

KMH = 1.0 / 3.6

PARAMS = (
    Param("road", "double_lane",
          "built-in road (double_lane, highway) or the path of a CSV file with columns x, y "
          "[, kappa, v]"),
    Param("speed", 0.0,
          "reference speed; 0 = from the road (CSV column v, or the paper's first speed of a "
          "built-in road), > 0 = this constant speed everywhere", "m/s", 0.0, 100.0),
    Param("max_abs_curvature", scenarios.MAX_ABS_CURVATURE,
          "largest |curvature| a road may have", "1/m", 1e-4, scenarios.MAX_ABS_CURVATURE),
    Param("min_points", scenarios.MIN_CSV_POINTS, "fewest points a road may have", "points",
          scenarios.MIN_CSV_POINTS, 10_000_000),
    Param("frame_id", MAP_FRAME, "frame of the path (header.frame_id)"),
    Param("publish_period", 0.0, "republish period of the latched pair; 0 = publish only on "
          "change", "s", 0.0, 3600.0),
    Param("diagnostics_period", 1.0, "period of the diagnostics status", "s", 0.05, 3600.0),
)


MIN_PUBLISH_PERIOD = 0.1  # s: republishing a whole path faster only loads DDS


@dataclass(frozen=True)
class LoadedRoad:
    name: str
    source: str              # the `road` parameter it came from
    path: ReferencePath
    speed: np.ndarray        # m/s per point
    speed_source: str        # "parameter", "csv column v", "built-in ... km/h"


class RoadError(ValueError):
    pass


def load_road(road: str, speed: float, max_abs_curvature: float, min_points: int) -> LoadedRoad:
    """The road and its speed profile, or RoadError with the reason (pure; no ROS)."""
    road = road.strip()
    if not road:
        raise RoadError("road is empty (a built-in name or a CSV file path)")
    try:
        if road in scenarios.BUILT_IN:
            scenario = scenarios.built_in(road)
        elif road.lower().endswith(".csv") or "/" in road:
            scenario = scenarios.from_csv(road)
        else:
            raise scenarios.ScenarioError(
                f"unknown road {road!r} (choose from {', '.join(scenarios.BUILT_IN)}, "
                "or give a CSV file path)")
        path = ReferencePath.from_points(scenario.path.x, scenario.path.y,
                                         curvature=scenario.path.curvature,
                                         min_points=int(min_points),
                                         max_abs_curvature=float(max_abs_curvature))
    except (scenarios.ScenarioError, PathError) as exc:
        raise RoadError(f"road {road!r}: {exc}") from None
    if speed > 0.0:
        profile, source = np.full(path.x.shape, float(speed)), "parameter speed"
    elif scenario.speed_profile is not None:
        profile, source = np.asarray(scenario.speed_profile, float), "csv column v"
    elif scenario.speeds_kmh:
        kmh = scenario.speeds_kmh[0]
        profile, source = np.full(path.x.shape, kmh * KMH), f"built-in {kmh:g} km/h"
    else:
        raise RoadError(f"road {road!r} has no speed column v and speed = 0: set speed > 0")
    return LoadedRoad(scenario.name, road, path, profile, source)


class PathServer(Node):
    def __init__(self):
        super().__init__("path_server")
        self._values: dict[str, Any] = declare_all(self, PARAMS)
        self._pub_path = self.create_publisher(Path, TOPIC_PATH, QOS_LATCHED)
        self._pub_profile = self.create_publisher(PointCloud2, TOPIC_PATH_PROFILE, QOS_LATCHED)
        self._pub_diag = self.create_publisher(DiagnosticArray, TOPIC_DIAGNOSTICS, QOS_DEFAULT)
        self._road: LoadedRoad | None = None
        self._msgs: tuple[Path, PointCloud2] | None = None
        self._error = ""
        self._refused = 0
        self._republish_timer = None
        self._diag_timer = None
        try:
            self._install(self._load(self._values))
        except RoadError as exc:
            self._refuse(str(exc))
        self._set_timers()
        self.add_on_set_parameters_callback(validator(PARAMS, self._apply))

    # -- loading -------------------------------------------------------------------------------

    @staticmethod
    def _load(values: dict[str, Any]) -> LoadedRoad:
        return load_road(values["road"], values["speed"], values["max_abs_curvature"],
                         values["min_points"])

    def _install(self, road: LoadedRoad) -> None:
        self._road = road
        self._error = ""
        self._msgs = path_to_msgs(road.path, road.speed, self.get_clock().now().to_msg(),
                                  self._values["frame_id"])
        self._publish()
        self.get_logger().info(
            f"road {road.source!r}: {road.path.x.size} points, {road.path.length:.1f} m, "
            f"speed {road.speed.min():.2f}..{road.speed.max():.2f} m/s ({road.speed_source})")
        self._publish_diagnostics()

    def _refuse(self, reason: str) -> None:
        self._error = reason
        self._refused += 1
        kept = (f"keeping {self._road.source!r}" if self._road is not None
                else "nothing published")
        self.get_logger().error(f"refused: {reason} ({kept})")
        self._publish_diagnostics(immediate=True)

    def _apply(self, changes: dict[str, Any]) -> str | None:
        new = {**self._values, **changes}
        period = new["publish_period"]
        if 0.0 < period < MIN_PUBLISH_PERIOD:
            return (f"publish_period = {period:g} s: 0 (latched only) or at least "
                    f"{MIN_PUBLISH_PERIOD:g} s (a whole path is republished each period)")
        timers_changed = any(k in changes for k in ("publish_period", "diagnostics_period"))
        if any(k in changes for k in ("road", "speed", "max_abs_curvature", "min_points",
                                      "frame_id")):
            try:
                road = self._load(new)
            except RoadError as exc:
                self._refuse(str(exc))
                return str(exc)
            self._values = new
            self._install(road)
        else:
            self._values = new
        if timers_changed:
            self._set_timers()
        return None

    # -- publishing ----------------------------------------------------------------------------

    def _set_timers(self) -> None:
        for timer in (self._republish_timer, self._diag_timer):
            if timer is not None:
                self.destroy_timer(timer)
        period = self._values["publish_period"]
        if 0.0 < period < MIN_PUBLISH_PERIOD:  # from a params file (live changes are refused)
            self.get_logger().warning(f"publish_period {period:g} s raised to "
                                      f"{MIN_PUBLISH_PERIOD:g} s")
            period = MIN_PUBLISH_PERIOD
        self._republish_timer = self.create_timer(period, self._publish) if period > 0 else None
        self._diag_timer = self.create_timer(self._values["diagnostics_period"],
                                             lambda: self._publish_diagnostics())

    def _publish(self) -> None:
        if self._msgs is not None:
            path, profile = self._msgs
            self._pub_path.publish(path)
            self._pub_profile.publish(profile)

    def _publish_diagnostics(self, immediate: bool = False) -> None:
        status = DiagnosticStatus(name=f"{self.get_name()}: road", hardware_id="path_server")
        values = {"road_parameter": self._values["road"], "refused": str(self._refused)}
        if self._road is not None:
            r = self._road
            values.update(published_road=r.source, points=str(r.path.x.size),
                          length_m=f"{r.path.length:.3f}", speed_source=r.speed_source,
                          stamp=f"{self._msgs[0].header.stamp.sec}."
                                f"{self._msgs[0].header.stamp.nanosec:09d}")
        if self._error:
            values["last_error"] = self._error
        if self._error and (immediate or self._road is None):
            status.level = DiagnosticStatus.ERROR
            status.message = self._error
        elif self._error:
            status.level = DiagnosticStatus.WARN
            status.message = (f"publishing {self._road.source!r}; the last change was refused: "
                              f"{self._error}")
        else:
            status.level = DiagnosticStatus.OK
            status.message = f"publishing {self._road.source!r}"
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._pub_diag.publish(msg)


def main(args=None) -> int:
    return run(PathServer, args, name="path_server")


if __name__ == "__main__":
    raise SystemExit(main())
