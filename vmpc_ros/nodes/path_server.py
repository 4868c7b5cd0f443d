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
- `road`: `double_lane` or `highway` (vmpc_ros.sim.scenarios), the path of a CSV file (header
  row; x, y in m; optional kappa in 1/m and v in m/s), a lanelet2 map (`.osm`) or a CommonRoad
  scenario (`.xml`). Read by `vmpc_ros.maps.reference.load_reference`, the same loader as
  vmpc-eval's.
- `route` (lanelet ids in driving order, "1001,1002,1003"), or `route_start` and `route_goal`
  (lanelet ids, 0 = none; routed by the map library): the route of a map road.
  `map_origin` ("lat,lon" in degrees; empty: the map's first node) places a lanelet2 map.
- `condition` (default true): CSV and map roads are conditioned (vmpc_ros.maps.conditioning:
  a smooth reference with continuous curvature, every vertex within `tolerance` m, sampled
  every `spacing` m; a CSV's kappa column is then ignored); false: used as they stand.
- `speed` (m/s): the reference speed. speed > 0: that constant speed everywhere, even if the
  road has a v column. speed = 0: from the road: the CSV's v column, or for a built-in road
  the paper's first test speed (double_lane 15 km/h, highway 100 km/h); a road without a
  speed is then refused (set speed > 0).
- `speed_profile`: `constant` (the speed above) or `curvature`: the speed above is the cap and
  the profile comes from the reference's curvature with `max_lateral_acceleration`,
  `max_acceleration` and `max_deceleration` (vmpc_ros.maps.speed_profile; it slows before a
  bend, not in it).
- `vehicle_file` (a vehicle YAML; empty: config/vehicle_sedan.yaml): its minimum turning
  radius L / tan(delta_max) bounds every road: a road whose curvature, or its points' own
  curvature, is tighter than that (or than `max_abs_curvature`, 1/m) is refused with the place
  and the radius. `min_points`: fewest points a road may have.
- `frame_id` (`map`), `publish_period` (s, 0 = latched only), `diagnostics_period` (s).

Validation and refusal: a road that fails (unknown name, unreadable or malformed CSV or map,
unknown lanelet, impossible route, too few points, repeated points, too tight: RoadError) is
refused with its reason in the log and an ERROR diagnostic; the last good path stays published.
A live parameter change (parameter service) is applied only if the resulting road loads (it is
loaded in the on-set callback and published in the post-set callback): else the set is rejected
(SetParametersResult successful=False, reason = the message) and the old parameters and path
stay. Setting `road` to its current value reloads the file. At start-up a bad road is logged
and reported, nothing is published and the node stays up, so that a later parameter set can fix
it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Path
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2

from vmpc_ros.core.params import ConfigError, ParamSpec, config_file, load_vehicle
from vmpc_ros.core.path import ReferencePath
from vmpc_ros.maps.conditioning import (
    DEFAULT_SPACING,
    DEFAULT_TOLERANCE,
    Conditioned,
    min_turning_radius,
)
from vmpc_ros.maps.reference import RoadError, RoadSource, load_reference, with_speed_profile
from vmpc_ros.maps.route import MapError, parse_route
from vmpc_ros.maps.speed_profile import SpeedLimits
from vmpc_ros.ros.interfaces import (
    MAP_FRAME,
    QOS_DEFAULT,
    QOS_LATCHED,
    TOPIC_DIAGNOSTICS,
    TOPIC_PATH,
    TOPIC_PATH_PROFILE,
    path_to_msgs,
)
from vmpc_ros.ros.main import run
from vmpc_ros.ros.parameters import declare_all, handle_changes
from vmpc_ros.sim import scenarios

KMH = 1.0 / 3.6

PARAMS = (
    ParamSpec("road", "double_lane",
              "built-in road (double_lane, highway), a CSV file with columns x, y [, kappa, v], a "
              "lanelet2 map (.osm) or a CommonRoad scenario (.xml)"),
    ParamSpec("route", "", "map roads: lanelet ids in driving order, e.g. '1001,1002' (or use "
              "route_start and route_goal)"),
    ParamSpec("route_start", 0, "map roads: start lanelet id, routed to route_goal (0 = none)",
              "id", 0, 2**62),
    ParamSpec("route_goal", 0, "map roads: goal lanelet id (0 = none)", "id", 0, 2**62),
    ParamSpec("map_origin", "", "lanelet2 maps: 'lat,lon' of the map frame origin (empty: the "
              "map's first node)", "deg"),
    ParamSpec("condition", True, "condition CSV and map roads (smooth, continuous curvature); "
              "false: use them as they stand"),
    ParamSpec("tolerance", DEFAULT_TOLERANCE, "conditioning: largest distance of an input vertex "
              "from the reference", "m", 0.001, 10.0),
    ParamSpec("spacing", DEFAULT_SPACING, "conditioning: distance between reference points", "m",
              0.05, 10.0),
    ParamSpec("speed", 0.0,
              "reference speed; 0 = from the road (CSV column v, or the paper's first speed of a "
              "built-in road), > 0 = this constant speed everywhere (the cap with speed_profile "
              "curvature)", "m/s", 0.0, 100.0),
    ParamSpec("speed_profile", "constant", "constant (the speed) or curvature (from the "
              "reference's curvature and the acceleration limits, capped at the speed)"),
    ParamSpec("max_lateral_acceleration", 2.0, "speed_profile curvature: lateral acceleration "
              "limit", "m/s^2", 0.1, 20.0),
    ParamSpec("max_acceleration", 1.0, "speed_profile curvature: acceleration limit", "m/s^2",
              0.05, 20.0),
    ParamSpec("max_deceleration", 1.5, "speed_profile curvature: deceleration limit (looking "
              "ahead)", "m/s^2", 0.05, 20.0),
    ParamSpec("vehicle_file", "", "vehicle YAML whose minimum turning radius bounds every road "
              "(empty: config/vehicle_sedan.yaml)"),
    ParamSpec("max_abs_curvature", scenarios.MAX_ABS_CURVATURE,
              "largest |curvature| a road may have (the vehicle's 1 / minimum turning radius "
              "bounds it too)", "1/m", 1e-4, scenarios.MAX_ABS_CURVATURE),
    ParamSpec("min_points", scenarios.MIN_CSV_POINTS, "fewest points a road may have", "points",
              scenarios.MIN_CSV_POINTS, 10_000_000),
    ParamSpec("frame_id", MAP_FRAME, "frame of the path (header.frame_id)"),
    ParamSpec("publish_period", 0.0, "republish period of the latched pair; 0 = publish only on "
              "change", "s", 0.0, 3600.0),
    ParamSpec("diagnostics_period", 1.0, "period of the diagnostics status", "s", 0.05, 3600.0),
)
ROAD_KEYS = ("road", "route", "route_start", "route_goal", "map_origin", "condition",
             "tolerance", "spacing", "speed", "speed_profile", "max_lateral_acceleration",
             "max_acceleration", "max_deceleration", "vehicle_file", "max_abs_curvature",
             "min_points", "frame_id")
SPEED_PROFILES = ("constant", "curvature")


MIN_PUBLISH_PERIOD = 0.1  # s: republishing a whole path faster only loads DDS


@dataclass(frozen=True)
class LoadedRoad:
    name: str
    source: str              # the `road` parameter it came from
    path: ReferencePath
    speed: np.ndarray        # m/s per point
    speed_source: str        # "parameter speed", "csv column v", "built-in ... km/h", ...
    conditioned: Conditioned | None
    lanelets: tuple[int, ...]
    min_turning_radius: float  # m, of the vehicle_file's vehicle


def _origin(text: str) -> tuple[float, float] | None:
    text = text.strip()
    if not text:
        return None
    try:
        lat, lon = (float(v) for v in text.split(","))
    except ValueError:
        raise RoadError(f"map_origin {text!r} is not 'lat,lon' in degrees") from None
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise RoadError(f"map_origin {text!r} is out of range (lat [-90, 90], lon [-180, 180])")
    return lat, lon


def load_road(values: dict[str, Any]) -> LoadedRoad:
    """The road and its speed profile from the node's parameter values, or RoadError with the
    reason (pure; no ROS)."""
    road = str(values["road"]).strip()
    try:
        vehicle = load_vehicle(config_file(values["vehicle_file"], "vehicle_sedan.yaml"))
    except ConfigError as exc:
        raise RoadError(f"vehicle_file: {exc}") from None
    r_min = min_turning_radius(vehicle.wheelbase, vehicle.max_steer_angle)
    if values["speed_profile"] not in SPEED_PROFILES:
        raise RoadError(f"speed_profile {values['speed_profile']!r}: choose from "
                        f"{', '.join(SPEED_PROFILES)}")
    has_route = bool(str(values["route"]).strip()) or values["route_start"] or values["route_goal"]
    try:
        route = (parse_route(values["route"], values["route_start"], values["route_goal"])
                 if has_route else None)
    except MapError as exc:
        raise RoadError(f"road {road!r}: {exc}") from None
    source = RoadSource(road, route, _origin(values["map_origin"]), bool(values["condition"]),
                        float(values["tolerance"]), float(values["spacing"]))
    bound = min(float(values["max_abs_curvature"]), 1.0 / r_min)
    ref = load_reference(source, bound)
    scenario, path = ref.scenario, ref.scenario.path
    if path.x.size < int(values["min_points"]):
        raise RoadError(f"road {road!r}: path has {path.x.size} points; at least "
                        f"{int(values['min_points'])} are needed")
    speed = float(values["speed"])
    if speed > 0.0:
        cap, source_text = speed, "parameter speed"
    elif scenario.speed_profile is not None:
        cap, source_text = None, "csv column v"
    elif scenario.speeds_kmh:
        kmh = scenario.speeds_kmh[0]
        cap, source_text = kmh / 3.6, f"built-in {kmh:g} km/h"
    else:
        raise RoadError(f"road {road!r} has no speed column v and speed = 0: set speed > 0")
    if values["speed_profile"] == "curvature":
        top = cap if cap is not None else float(np.max(scenario.speed_profile))
        limits = SpeedLimits(top, float(values["max_lateral_acceleration"]),
                             float(values["max_acceleration"]), float(values["max_deceleration"]))
        profile = with_speed_profile(scenario, limits).speed_profile
        source_text = (f"curvature profile (a_lat {limits.max_lateral_acceleration:g} m/s^2, "
                       f"cap {top:.2f} m/s from {source_text})")
    elif cap is not None:
        profile = np.full(path.x.shape, cap)
    else:
        profile = np.asarray(scenario.speed_profile, float)
    return LoadedRoad(scenario.name, road, path, profile, source_text, ref.conditioned,
                      ref.lanelets, r_min)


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
        self._checked_road: LoadedRoad | None = None  # loaded by _check, installed by _apply
        try:
            self._install(self._load(self._values))
        except RoadError as exc:
            self._refuse(str(exc))
        self._set_timers()
        handle_changes(self, PARAMS, self._check, self._apply)

    # -- loading -------------------------------------------------------------------------------

    @staticmethod
    def _load(values: dict[str, Any]) -> LoadedRoad:
        return load_road(values)

    def _install(self, road: LoadedRoad) -> None:
        self._road = road
        self._error = ""
        self._msgs = path_to_msgs(road.path, road.speed, self.get_clock().now().to_msg(),
                                  self._values["frame_id"])
        self._publish()
        detail = (road.conditioned.summary() if road.conditioned is not None
                  else f"{road.path.x.size} points, {road.path.length:.1f} m")
        lanelets = f" lanelets {','.join(map(str, road.lanelets))}," if road.lanelets else ""
        self.get_logger().info(
            f"road {road.source!r}:{lanelets} {detail}, speed {road.speed.min():.2f}.."
            f"{road.speed.max():.2f} m/s ({road.speed_source})")
        self._publish_diagnostics()

    def _refuse(self, reason: str) -> None:
        self._error = reason
        self._refused += 1
        kept = (f"keeping {self._road.source!r}" if self._road is not None
                else "nothing published")
        self.get_logger().error(f"refused: {reason} ({kept})")
        self._publish_diagnostics(immediate=True)

    def _check(self, changes: dict[str, Any]) -> str | None:
        """on-set: the road the changes give is loaded (not installed); a road that fails is
        refused (logged and reported, the set rejected)."""
        new = {**self._values, **changes}
        self._checked_road = None
        period = new["publish_period"]
        if 0.0 < period < MIN_PUBLISH_PERIOD:
            return (f"publish_period = {period:g} s: 0 (latched only) or at least "
                    f"{MIN_PUBLISH_PERIOD:g} s (a whole path is republished each period)")
        if any(k in changes for k in ROAD_KEYS):
            try:
                self._checked_road = self._load(new)
            except RoadError as exc:
                self._refuse(str(exc))
                return str(exc)
        return None

    def _apply(self, changes: dict[str, Any]) -> None:
        """post-set: the values `_check` accepted, the road it loaded published."""
        self._values = {**self._values, **changes}
        road, self._checked_road = self._checked_road, None
        if road is not None:
            self._install(road)
        if any(k in changes for k in ("publish_period", "diagnostics_period")):
            self._set_timers()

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
                          min_turning_radius_m=f"{r.min_turning_radius:.3f}",
                          stamp=f"{self._msgs[0].header.stamp.sec}."
                                f"{self._msgs[0].header.stamp.nanosec:09d}")
            if r.lanelets:
                values["lanelets"] = ",".join(map(str, r.lanelets))
            if r.conditioned is not None:
                values.update(max_vertex_deviation_m=f"{r.conditioned.max_deviation:.4f}",
                              max_abs_curvature=f"{r.conditioned.max_abs_curvature:.5g}",
                              max_curvature_s_m=f"{r.conditioned.max_curvature_s:.2f}")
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
