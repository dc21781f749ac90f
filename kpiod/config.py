"""The daemon's configuration: a TOML file parsed into frozen dataclasses before the daemon reports
ready, so a bad file fails the start (visibly, through systemd's start limit), never the dive.

Every key carries its unit in its name (`watchdog_s`, `depth_max_m`, `stream_rate_hz`) and in its
field metadata `{"unit": …, "range": (lo, hi), "doc": …}`; the strict walker of
kpiod/schema.py checks types and ranges from that metadata, and `reference_markdown()` generates
docs/configuration.md's tables from it.

Parsing rules (kpiod/schema.py, shared with the scenario files): unknown keys are refused, named
with the closest known key (a typo must never fall back to a default); an int is accepted where
a float is expected, a bool never where a number is; every error is a `ConfigError` naming the
key path, e.g. `$.dvl.watchdog_s: expected float, got str '0.6'`. `schema_version` must be
present and equal `SCHEMA_VERSION`; retired keys are never reused (`loop.rate_hz`: the loop runs
at `kpiod.RATE_HZ` only, docs/decisions/0210-loop-rate-fixed-at-25-hz.md).

The effective configuration — defaults filled in, the mission file inlined — is written back as
TOML by `dump_config`; that text and its SHA-256 (`config_text_and_hash`) go into the recording
header, so a replay builds exactly the same Core.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal, get_args, get_origin, get_type_hints

from kpiod import DT_S, RATE_HZ
from kpiod.protocol.dvl_limits import DEFAULT_LIMITS, DvlLimits
from kpiod.schema import SchemaError, build, describe, parse_toml, read_text, type_name
from kpiod.schema import key as _key

SCHEMA_VERSION = 1
PACKAGED_MODEL = Path(__file__).parent / "data" / "default_model.npz"

Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]
Vec8i = tuple[int, int, int, int, int, int, int, int]
Range2 = tuple[float, float]
YAW_MAX_RAD = 7
"""Largest |yaw| of a set-point (rad): a little more than a turn either way."""


class ConfigError(SchemaError):
    """A configuration that cannot be used; the message names the key path and the fault."""


# --- sections ---------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class LoopConfig:
    """The control loop's clock: 25 Hz (`kpiod.RATE_HZ`), not configurable."""

    RETIRED_KEYS: ClassVar[dict[str, tuple[Any, str]]] = {
        "rate_hz": (RATE_HZ, f"removed: the loop runs at {RATE_HZ:g} Hz only (Δt = {DT_S:g} s, "
                             "the packaged model's, the simulator's and the SITL's); delete the "
                             "key (docs/decisions/0210-loop-rate-fixed-at-25-hz.md)"),
    }
    """`rate_hz = 25` still loads (files and recordings written before the removal)."""

    late_window_s: float = _key(1.0, "Window over which late (skipped) ticks are counted.",
                                "s", 0.1, 60)
    late_max: int = _key(5, "Late ticks within late_window_s that trigger HOLD (loop_late).",
                         "ticks", 1, 10000)


@dataclass(frozen=True, slots=True)
class DvlConfig:
    """The Water Linked A50 DVL: transport, mounting and staleness."""

    transport: Literal["tcp", "serial"] = _key("tcp", "tcp: JSON on TCP; serial: the A50's "
                                               "serial protocol.")
    host: str = _key("192.168.2.95", "A50 address (tcp transport), numeric: the static address to "
                     "give the A50 on BlueOS's tether subnet 192.168.2.0/24 (its factory default "
                     "is DHCP, with the fallback 192.168.194.95 on its own subnet).")
    port: int = _key(16171, "A50 TCP JSON port.", "", 1, 65535)
    serial_device: str = _key("/dev/ttyUSB0", "Serial device (serial transport).")
    serial_baud: int = _key(115200, "Serial baud rate (serial transport).", "Bd", 1200, 4000000)
    yaw_offset_deg: float = _key(0.0, "A50 yaw relative to body x, clockwise from above, on top "
                                 "of the DVL's own mounting_rotation_offset.", "deg", -180, 180)
    lever_arm_m: Vec3 = _key((0.0, 0.0, 0.0), "A50 origin relative to the centre of gravity, "
                             "body FRD.", "m", -2, 2)
    watchdog_s: float = _key(0.6, "A velocity older than this is stale: u, v, w (and x, y) are "
                             "masked and the state goes DEGRADED.", "s", 0.05, 10)
    use_dead_reckoning: bool = _key(False, "x, y from the A50's dead-reckoning report rotated "
                                    "into the mission frame, instead of integrating velocity.")
    plausible_speed_mps: float = _key(
        DEFAULT_LIMITS.speed_mps, "Largest plausible velocity component (and beam velocity) in a "
        "DVL report; beyond it the report is an invalid record (implausible_speed). The A50 is "
        "rated to 2 m/s, the BlueROV2 Heavy tops out near 1.5 m/s.", "m/s", 0.1, 20)
    plausible_altitude_m: float = _key(
        DEFAULT_LIMITS.altitude_m, "Largest plausible altitude (and half the largest beam "
        "distance); beyond it: implausible_altitude. The A50 locks to 50 m; raise it for an "
        "A125 (125 m).", "m", 1, 1000)
    plausible_position_m: float = _key(
        DEFAULT_LIMITS.position_m, "Largest plausible |x|, |y|, |z| and std of a dead-reckoning "
        "report (DVL frame, since its last reset); beyond it: implausible_position / "
        "implausible_std.", "m", 10, 1000000)


@dataclass(frozen=True, slots=True)
class AutopilotConfig:
    """The ArduSub autopilot link (MAVLink2)."""

    endpoint: str = _key("tcp:127.0.0.1:5777", "MAVLink endpoint in pymavlink syntax: "
                         "tcp:HOST:PORT, udpout:HOST:PORT, udpin:HOST:PORT, serial:DEVICE:BAUD. "
                         "The default is BlueOS's router, its internal TCP link; a dedicated UDP "
                         "endpoint: docs/install.md.",
                         pattern=r"^(udpin|udpout|tcp):(\[[^\]\s]+\]|[^:\s]+):\d{1,5}$"
                                 r"|^serial:[^:\s]+:\d+$",
                         form="an endpoint udpin|udpout|tcp:HOST:PORT or serial:DEVICE:BAUD "
                              "(the kinds the shell opens, kpiod/io/links.py)")
    target_system: int = _key(1, "The autopilot's system id.", "", 1, 255)
    target_component: int = _key(1, "The autopilot's component id.", "", 1, 255)
    source_system: int = _key(255, "The system id the daemon's overrides (or MANUAL_CONTROL) "
                              "go out as. ArduSub accepts them only from SYSID_MYGCS "
                              "(MAV_GCS_SYSID on master, default 255); sharing 255 with the "
                              "topside masks tether loss from ArduSub's own GCS and pilot "
                              "failsafes (the daemon's topside watchdog covers that). "
                              "Everything else the daemon sends goes out as a component of the "
                              "vehicle (target_system, source_component).", "", 1, 255)
    source_component: int = _key(191, "The daemon's component id, with source_system for its "
                                 "overrides and with target_system for its heartbeat, "
                                 "telemetry, texts and answers; the ground station addresses "
                                 "its commands to (target_system, this). 191 (onboard "
                                 "computer): Cockpit disables its joystick only on 255/190 or "
                                 "255/240.", "", 1, 255)
    mode: Literal["stabilize", "manual"] = _key("stabilize", "The ArduSub mode the daemon "
                                                "engages in; any other mode disengages it.")
    output: Literal["rc_override", "manual_control", "can"] = _key(
        "rc_override", "rc_override: absolute PWM on ch1-6; manual_control: sticks x1000 "
        "(needs ArduSub's pilot gain at 1.0); can: DroneCAN thruster commands.")
    depth_source: Literal["scaled_pressure2", "scaled_pressure", "scaled_pressure3"] = _key(
        "scaled_pressure2", "The message whose press_abs is the external (Bar30) sensor.")
    surface_pressure_hpa: float = _key(0.0, "Surface pressure; 0 = capture it from the first "
                                       "surface_samples samples at start-up (at the surface; "
                                       "a start under water reuses the kept one, "
                                       "surface_pressure_file); > 0 = always this value.",
                                       "hPa", 0, 2000)
    surface_samples: int = _key(25, "Pressure samples averaged for the surface capture.",
                                "", 1, 1000)
    surface_pressure_file: str = _key("surface_pressure.json", "Where a captured surface "
                                      "pressure is kept (relative to the state directory). A "
                                      "start whose first samples read more than submerged_m "
                                      "below the kept value reuses it instead of zeroing the "
                                      "depth there; empty = capture at every start.")
    submerged_m: float = _key(0.3, "Depth below the kept surface pressure from which a start "
                              "counts as under water (the kept value is reused); shallower, "
                              "the surface pressure is captured afresh and kept.", "m", 0.05, 10)
    surface_pressure_max_age_h: float = _key(12.0, "A kept surface pressure older than this is "
                                             "not reused (the weather moves the surface "
                                             "pressure by some hPa, cm of depth, a day).",
                                             "h", 0.1, 8760)
    water_specific_gravity: float = _key(1.0, "Water density / 1000 kg/m³ (fresh 1.0, sea "
                                         "1.024).", "", 0.9, 1.1)
    heartbeat_watchdog_s: float = _key(2.5, "Autopilot HEARTBEAT age that releases the "
                                       "override (armed state and mode unknown).", "s", 0.5, 30)
    attitude_watchdog_s: float = _key(0.3, "ATTITUDE age beyond which ψ, r (and x, y) are "
                                      "masked and the state goes HOLD.", "s", 0.04, 10)
    depth_watchdog_s: float = _key(0.5, "Depth sample age beyond which z is masked and the "
                                   "state goes HOLD.", "s", 0.04, 10)
    stream_rate_hz: float = _key(25.0, "Rate requested for ATTITUDE and the depth message "
                                 "(MAV_CMD_SET_MESSAGE_INTERVAL).", "Hz", 1, 50)
    interval_reassert_s: float = _key(10.0, "Period of re-sending the interval requests (rates "
                                      "are per link; another client may change them).",
                                      "s", 1, 600)
    local_address: str = _key("", "The numeric address a udpout endpoint sends from (its "
                              "socket binds an ephemeral port there); empty = loopback "
                              "(127.0.0.1, or ::1 for an IPv6 peer). Only datagrams from the "
                              "endpoint's HOST:PORT are taken; udpin binds the endpoint's own "
                              "HOST and locks to its first sender.")
    signing_key_file: str = _key("", "MAVLink2 signing key file: the shell signs every frame "
                                 "sent and the core refuses every inbound frame on the "
                                 "autopilot link that is unsigned or not signed with this key "
                                 "(docs/install.md); empty = unsigned.")


@dataclass(frozen=True, slots=True)
class CanConfig:
    """The DroneCAN bus of output = "can": the daemon's own esc.RawCommand to the eight ESCs.

    No autopilot mixes or stabilises on this path: kpiod/control/thrusters.py allocates all
    six axes and holds roll and pitch."""

    interface: Literal["socketcan", "virtual"] = _key(
        "socketcan", "python-can interface: socketcan on a vehicle; virtual (in-process) for "
        "tests and the simulator.")
    channel: str = _key("can0", "The bus: can0, vcan0, or a virtual channel's name.")
    node_id: int = _key(100, "The daemon's DroneCAN node id; unique on the bus (ArduPilot's "
                        "own node is 10 by default).", "", 1, 127)
    priority: int = _key(7, "Transfer priority, 0 highest; ArduPilot sends RawCommand at 7.",
                         "", 0, 31)
    esc_index: Vec8i = _key((0, 1, 2, 3, 4, 5, 6, 7), "RawCommand array index of thruster T1…T8 "
                            "(each ESC's esc_index parameter); distinct.", "", 0, 19)
    esc_direction: Vec8i = _key((1, 1, 1, 1, 1, 1, 1, 1), "Per thruster T1…T8, +1 or -1: the "
                                "sign from motor output to ESC command (MOT_n_DIRECTION; +1: "
                                "positive output is the strong branch).", "", -1, 1)
    roll_pitch_kp_nm_per_rad: float = _key(
        0.0, "Roll/pitch hold of the allocation: K = -kp·φ, M = -kp·θ on the measured attitude; "
        "0 = K = M = 0 demanded (the Heavy's buoyancy rights it slowly).", "N·m/rad", 0, 50)


@dataclass(frozen=True, slots=True)
class TopsideConfig:
    """The ground station (QGroundControl, Cockpit) whose heartbeat proves the tether alive."""

    system_id: int = _key(255, "The ground station's system id.", "", 1, 255)
    component_id: int = _key(0, "The ground station's component id; 0 = any component other "
                             "than the daemon's own.", "", 0, 255)
    heartbeat_watchdog_s: float = _key(3.0, "Topside HEARTBEAT age that triggers loss_action; "
                                       "armed on the first topside heartbeat.", "s", 0.5, 60)
    loss_action: Literal["hold", "surface", "release"] = _key(
        "surface", "Failsafe on topside loss while engaged (the daemon's overrides hide it from "
        "ArduSub's FS_GCS).")


@dataclass(frozen=True, slots=True)
class CascadeConfig:
    """Cascade gains per axis x/surge, y/sway, z/heave, yaw (the defaults of CascadeGains in
    kpiod/control/cascade.py); the speed and command limits live in [safety]."""

    kp_pos: Vec4 = _key((0.35, 0.35, 0.35, 0.35), "Outer P: m/s per m; yaw rad/s per rad.",
                        "1/s", 0, 100)
    kd_pos: Vec4 = _key((0.1, 0.1, 0.1, 0.1), "Outer D on the measurement: m/s per m/s.",
                        "", 0, 100)
    ki_pos: Vec4 = _key((0.02, 0.02, 0.02, 0.0), "Outer I: m/s per m·s; yaw rad/s per rad·s "
                        "(removes the offset a current leaves).", "1/s²", 0, 10)
    integral_band: Vec4 = _key((0.3, 0.3, 0.3, 0.3), "The outer I integrates only while |error| "
                               "is below this (m; yaw rad).", "m", 0, 100)
    integral_max: Vec4 = _key((0.15, 0.15, 0.15, 0.1), "Largest outer I term (m/s; yaw rad/s).",
                              "m/s", 0, 10)
    kp_vel: Vec4 = _key((120.0, 120.0, 150.0, 12.0), "Inner P: N per m/s; yaw N·m per rad/s.",
                        "N·s/m", 0, 10000)
    ki_vel: Vec4 = _key((40.0, 40.0, 60.0, 4.0), "Inner I: N per m; yaw N·m per rad.",
                        "N/m", 0, 10000)
    kd_vel: Vec4 = _key((0.0, 0.0, 0.0, 0.0), "Inner D on the measurement: N·s per m/s; yaw "
                        "N·m·s per rad/s.", "N·s²/m", 0, 10000)


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    """Which controller, with which model and delay."""

    kind: Literal["kpio", "kpo", "pid", "kpio-exact"] = _key(
        "kpio", "kpio: the paper's PI observer-predictor chain (the default: most robust over "
        "the robustness matrix, docs/decisions/0232-default-by-robustness.md); kpio-exact: PI "
        "observer + exact rollout; kpo: without the integral state; pid: the cascade on the "
        "measurement.")
    innovation: Literal["propagated"] = _key(
        "propagated", "Retired: the kpio/kpo chains run the propagated innovation only (eq. 20's "
        "delayed form diverged in closed loop and was removed, docs/decisions/"
        "0018-delayed-form-removed.md); the key is still read so that older files and "
        "recordings load.")
    assumed_delay_s: float | Literal["auto"] = _key(
        "auto", "Input delay τ the predictors see ahead (whole ticks), or \"auto\": the "
        "controller (kpio, kpo or kpio-exact) follows the delay estimated online within "
        "[delay_min_s, delay_max_s], starting at delay_initial_s (docs/delay.md; the default "
        "by the robustness matrix, docs/decisions/0045-auto-by-default.md; pid ignores it).",
        "s", 0, 10)
    delay_min_s: float = _key(0.2, "With assumed_delay_s = \"auto\": the shortest delay searched "
                              "(whole ticks; an estimate on it, other than 0, is a fault: the "
                              "delay may be shorter).", "s", 0, 10)
    delay_max_s: float = _key(5.0, "With assumed_delay_s = \"auto\": the longest delay searched "
                              "(whole ticks); an estimate on it is a fault.", "s", 0.2, 10)
    delay_initial_s: float = _key(2.0, "With assumed_delay_s = \"auto\": the delay run until the "
                                  "first estimate, within [delay_min_s, delay_max_s] "
                                  "(docs/decisions/0043-auto-delay.md).", "s", 0, 10)
    n_predictors: int = _key(0, "Predictors in the chain (τ/n whole); 0 = automatic: the "
                             "stored design whose link is closest to 5 ticks (with "
                             "\"auto\": ⌈τ/5⌉ links, the last one shorter; leave it 0).",
                             "", 0, 250)
    model_file: str = _key("", "Model file (.npz); empty = the packaged "
                           "kpiod/data/default_model.npz.")
    allow_sim_model: bool = _key(False, "Accept a model fitted on simulated data "
                                 "(metadata training_source = 'sim'); keep false on a vehicle.")
    max_link_time_constant_s: float = _key(30.0, "Refuse a predictor link slower than this "
                                           "(the kpio chain's discrepancy: 27.9 s, docs/decisions/"
                                           "0231-chain-peak-gain-bound.md).", "s", 0.1, 1000)
    cascade: CascadeConfig = _key(CascadeConfig(), "Cascade gains.")


@dataclass(frozen=True, slots=True)
class SafetyConfig:
    """Limits and the failsafe policy (the states are in kpiod/safety.py)."""

    depth_max_m: float = _key(30.0, "Depth beyond which the vehicle SURFACEs.", "m", 0.5, 300)
    geofence_x_m: Range2 = _key((-50.0, 50.0), "Allowed x (north) in the mission frame; "
                                "outside: HOLD.", "m", -10000, 10000)
    geofence_y_m: Range2 = _key((-50.0, 50.0), "Allowed y (east) in the mission frame; "
                                "outside: HOLD.", "m", -10000, 10000)
    speed_max_mps: Vec3 = _key((0.5, 0.5, 0.4), "Outer-loop body speed limit u, v, w (u, v "
                               "jointly, as an ellipse).", "m/s", 0, 3)
    yaw_rate_max_rps: float = _key(0.6, "Outer-loop yaw rate limit.", "rad/s", 0, 3)
    force_max_n: Vec3 = _key((129.0, 129.0, 160.0), "Command limit X, Y, Z.", "N", 0, 500)
    yaw_moment_max_nm: float = _key(34.5, "Command limit N.", "N·m", 0, 200)
    force_rate_max_nps: Vec3 = _key((600.0, 600.0, 600.0), "Command rate limit X, Y, Z.",
                                    "N/s", 0, 100000)
    yaw_moment_rate_max_nmps: float = _key(150.0, "Command rate limit N.", "N·m/s", 0, 100000)
    dvl_degraded_max_s: float = _key(3.0, "Longest DVL gap (time since the last valid "
                                     "velocity) before HOLD; between dvl.watchdog_s and this "
                                     "the state is DEGRADED, the predictor carrying the pose.",
                                     "s", 0.05, 60)
    hold_action: Literal["hold", "neutral"] = _key(
        "hold", "HOLD: hold the pose at entry with the axes still measured (others neutral), "
        "or neutral on every axis.")
    surface_thrust_n: float = _key(30.0, "Upward thrust in SURFACE (0 = neutral, buoyancy "
                                   "only).", "N", 0, 150)
    leak_action: Literal["surface", "hold", "release", "warn"] = _key(
        "surface", "Failsafe when the autopilot reports a leak (warn = event only).")
    battery_min_v: float = _key(0.0, "Battery voltage below which (for battery_low_s) the "
                                "vehicle SURFACEs; 0 = off.", "V", 0, 60)
    battery_low_s: float = _key(10.0, "Time the voltage must stay below battery_min_v (load "
                                "sag is not a failsafe).", "s", 0, 600)
    hysteresis_ticks: int = _key(25, "Ticks a cause must stay clear before DEGRADED or HOLD "
                                 "recovers.", "ticks", 1, 10000)
    competing_pilot_s: float = _key(1.0, "A deflected pilot stream (beyond pilot_deflection) "
                                    "within this refuses engage.", "s", 0.1, 60)
    pilot_deflection: float = _key(0.1, "Stick deflection from another pilot source (of full "
                                   "stick: MANUAL_CONTROL x, y, r / 1000 and (z - 500) / 500; an "
                                   "override's |PWM - 1500| / 400) beyond which the daemon "
                                   "releases to that pilot at once; a stream within it (a "
                                   "centred joystick) leaves the daemon engaged.", "", 0.02, 0.9)
    neutral_ticks: int = _key(5, "Neutral overrides sent before any release (start, stop, "
                              "failsafe).", "ticks", 5, 250)
    release_ticks: int = _key(5, "Release overrides (0) sent, repeated, after the neutral "
                              "ones.", "ticks", 1, 250)


@dataclass(frozen=True, slots=True)
class Waypoint:
    """A set-point of the mission: local NED (m), yaw (rad), held for hold_s once reached."""

    x_m: float = _key(0.0, "North.", "m", -10000, 10000)
    y_m: float = _key(0.0, "East.", "m", -10000, 10000)
    z_m: float = _key(0.0, "Depth (down).", "m", 0, 300)
    yaw_rad: float = _key(0.0, "Heading, from north, clockwise.", "rad", -YAW_MAX_RAD, YAW_MAX_RAD)
    hold_s: float = _key(0.0, "Time held once accepted before the next waypoint.", "s", 0, 86400)


@dataclass(frozen=True, slots=True)
class MissionPlan:
    """A mission: waypoints and how they are followed (also the format of a mission file)."""

    accept_radius_m: float = _key(0.3, "Distance to a waypoint that accepts it.", "m",
                                  0.01, 100)
    accept_yaw_rad: float = _key(0.1, "Heading error that accepts a waypoint.", "rad",
                                 0.001, 3.1416)
    speed_mps: float = _key(0.0, "Speed of the reference along each leg; 0 = a step to each "
                            "waypoint.", "m/s", 0, 2)
    yaw_rate_rps: float = _key(0.0, "Turn rate of the reference yaw; 0 = a step.", "rad/s",
                               0, 2)
    repeat: bool = _key(False, "Start over after the last waypoint (else hold it).")
    waypoints: tuple[Waypoint, ...] = _key((), "[[mission.waypoints]] tables, in order (at most "
                                           "256).", max_items=256)


@dataclass(frozen=True, slots=True)
class MissionConfig(MissionPlan):
    """The configured mission, started by `kpiod ctl mission`."""

    file: str = _key("", "Mission file (TOML, the keys of this section without `file`), read at "
                     "load and inlined; empty = the waypoints here.")


@dataclass(frozen=True, slots=True)
class DelayConfig:
    """An injected input delay before the output (reproduces the paper's experiments)."""

    delay_s: float = _key(0.0, "Injected delay (whole ticks); failsafe commands bypass it.",
                          "s", 0, 10)


@dataclass(frozen=True, slots=True)
class RecordConfig:
    """The recorder (kpiod/record)."""

    enabled: bool = _key(True, "Record rx, tx, events and per-tick summaries.")
    directory: str = _key("/var/lib/kpiod/recordings", "Where recordings are written.")
    rotate_mb: float = _key(256.0, "Segment size at which a recording rotates.", "MB",
                            1, 100000)
    max_total_mb: float = _key(10000.0, "Largest total size of the recordings in `directory`: "
                               "when a recording starts and at each rotation the oldest files "
                               "are deleted until the rest and one full segment fit; never the "
                               "file being written; 0 = no limit.", "MB", 0, 10000000)
    keep_days: float = _key(0.0, "Recordings last modified longer ago than this are deleted when "
                            "a recording starts and at each rotation (by the wall clock); "
                            "0 = kept whatever their age.", "days", 0, 36500)


@dataclass(frozen=True, slots=True)
class CtlConfig:
    """The local control socket (`kpiod ctl`)."""

    socket_path: str = _key("/run/kpiod/ctl.sock", "Unix socket for JSON-line commands.")
    owner: str = _key("", "User allowed to command (a name or a numeric uid), checked with "
                      "SO_PEERCRED on every connection besides the socket file's mode 0660; "
                      "empty = the daemon's own user.")
    group: str = _key("", "Group whose members may command too (a name or a numeric gid: the "
                      "peer's primary group, or a member listed in the group database at "
                      "start); empty = the daemon's own primary group.")


@dataclass(frozen=True, slots=True)
class IdentifyConfig:
    """The identification flight of `kpiod ctl identify` (docs/install.md, "Identify and fit your vehicle").

    Excitation segments of per-axis force holds around the hold's trim, a hold of the start
    pose between them (kpiod/control/identification.py)."""

    duration_max_s: float = _key(600.0, "Longest identification; its excitation table is "
                                 "built at start-up.", "s", 10, 3600)
    seed: int = _key(1, "Seed of the excitation: the same seed gives the same forces.",
                     "", 0, 2**31 - 1)
    segment_s: float = _key(20.0, "Length of an excitation segment.", "s", 2, 600)
    rest_s: float = _key(10.0, "Hold of the start pose after each segment.", "s", 1, 600)
    hold_s: Range2 = _key((1.0, 4.0), "Each axis' force is held for a time uniform in this "
                          "range.", "s", 0.04, 60)
    zero_fraction: float = _key(0.25, "Share of the holds at zero force.", "", 0, 0.9)
    force_max_n: Vec3 = _key((60.0, 60.0, 80.0), "Largest excitation X, Y, Z on top of the "
                             "trim; amplitudes are log-uniform in [min_fraction, 1] times "
                             "this, the sign random. [safety] force_max_n still limits the "
                             "command.", "N", 0, 500)
    yaw_moment_max_nm: float = _key(12.0, "Largest excitation N (STABILIZE: the nominal torque "
                                    "of the yaw-rate demand).", "N·m", 0, 200)
    min_fraction: float = _key(0.01, "Smallest non-zero amplitude as a fraction of the "
                               "largest (station keeping lives at a few newtons).", "",
                               0.001, 1)
    radius_m: float = _key(3.0, "Horizontal distance from the start pose at which a segment "
                           "ends early (the hold brings the vehicle back).", "m", 0.1, 100)
    depth_band_m: float = _key(1.0, "Depth change from the start at which a segment ends "
                               "early.", "m", 0.05, 50)


@dataclass(frozen=True, slots=True)
class Config:
    """The whole configuration file."""

    schema_version: int = _key(SCHEMA_VERSION, "Configuration schema version (required).",
                               "", 1, 1000)
    loop: LoopConfig = _key(LoopConfig(), "The control loop.")
    dvl: DvlConfig = _key(DvlConfig(), "The DVL.")
    autopilot: AutopilotConfig = _key(AutopilotConfig(), "The autopilot link.")
    can: CanConfig = _key(CanConfig(), "The DroneCAN thruster bus.")
    topside: TopsideConfig = _key(TopsideConfig(), "The ground station.")
    controller: ControllerConfig = _key(ControllerConfig(), "The controller.")
    safety: SafetyConfig = _key(SafetyConfig(), "Limits and failsafes.")
    mission: MissionConfig = _key(MissionConfig(), "The mission.")
    delay: DelayConfig = _key(DelayConfig(), "Injected delay.")
    record: RecordConfig = _key(RecordConfig(), "Recording.")
    ctl: CtlConfig = _key(CtlConfig(), "Control socket.")
    identify: IdentifyConfig = _key(IdentifyConfig(), "Identification flight.")


# --- loading ------------------------------------------------------------------------------------


def parse_config(text: str, base_dir: Path | None = None) -> Config:
    """A Config from TOML text; a mission file is read relative to base_dir (default: cwd)."""
    try:
        data = parse_toml(text, "$")
        if "schema_version" not in data:
            raise ConfigError(f"$: missing key 'schema_version' (this kpiod reads "
                              f"{SCHEMA_VERSION})")
        version = data["schema_version"]
        if version != SCHEMA_VERSION or isinstance(version, bool):
            raise ConfigError(f"$.schema_version: {describe(version)} is not supported; this "
                              f"kpiod reads schema_version = {SCHEMA_VERSION}")
        config = build(Config, data, "$")
    except SchemaError as err:
        raise ConfigError(str(err)) from None
    if config.mission.file:
        config = _inline_mission(config, base_dir or Path.cwd())
    _check_consistency(config)
    return config


def load_config(path: str | Path) -> Config:
    """Read and validate a configuration file; ConfigError names the file and the key path."""
    path = Path(path)
    try:
        text = read_text(path)
    except OSError as err:
        raise ConfigError(f"{path}: cannot read: {err.strerror or err}") from err
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path}: not UTF-8 text ({err})") from err
    except SchemaError as err:
        raise ConfigError(f"{path}: {err}") from None
    try:
        return parse_config(text, path.parent)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from err


def parse_mission(text: str) -> MissionPlan:
    """A mission plan from TOML text (a mission file, or `kpiod ctl mission`'s content); any
    fault is a ConfigError."""
    try:
        return build(MissionPlan, parse_toml(text, "mission"), "mission")
    except SchemaError as err:
        raise ConfigError(str(err)) from None


def _inline_mission(config: Config, base_dir: Path) -> Config:
    mission = config.mission
    if mission.waypoints:
        raise ConfigError("$.mission: give either waypoints or file, not both")
    path = Path(mission.file)
    path = path if path.is_absolute() else base_dir / path
    try:
        plan = parse_mission(read_text(path))
    except OSError as err:
        raise ConfigError(f"$.mission.file: cannot read {path}: {err.strerror or err}") from err
    except (SchemaError, UnicodeDecodeError) as err:
        raise ConfigError(f"$.mission.file {path}: {err}") from err
    inlined = MissionConfig(**{f.name: getattr(plan, f.name)
                               for f in dataclasses.fields(MissionPlan)})
    return dataclasses.replace(config, mission=inlined)


def ticks(seconds: float, rate_hz: float) -> int:
    """A duration in whole loop ticks (rounded, at least 1 for a positive duration)."""
    n = int(round(seconds * rate_hz))
    return max(n, 1) if seconds > 0.0 else 0


def _check_consistency(config: Config) -> None:
    """Rules between keys (ranges of single keys are checked by the walker)."""
    s, rate = config.safety, RATE_HZ
    for name in ("geofence_x_m", "geofence_y_m"):
        lo, hi = getattr(s, name)
        if not lo < hi:
            raise ConfigError(f"$.safety.{name}: lower bound {lo} must be below upper {hi}")
    for i, wp in enumerate(config.mission.waypoints):
        problem = check_setpoint(s, wp.x_m, wp.y_m, wp.z_m)
        if problem:
            raise ConfigError(f"$.mission.waypoints[{i}]: {problem}")
    _check_delay(config.controller, rate)
    if s.dvl_degraded_max_s < config.dvl.watchdog_s:
        raise ConfigError(f"$.safety.dvl_degraded_max_s: {s.dvl_degraded_max_s} s is shorter "
                          f"than $.dvl.watchdog_s = {config.dvl.watchdog_s} s")
    lo, hi = config.identify.hold_s
    if not lo < hi:
        raise ConfigError(f"$.identify.hold_s: lower bound {lo} must be below upper {hi}")
    can = config.can
    if len(set(can.esc_index)) != len(can.esc_index):
        raise ConfigError(f"$.can.esc_index: {list(can.esc_index)} names an ESC twice")
    if 0 in can.esc_direction:
        raise ConfigError(f"$.can.esc_direction: {list(can.esc_direction)}: each must be +1 or -1")
    if (config.topside.system_id == config.autopilot.source_system
            and config.topside.component_id == config.autopilot.source_component):
        raise ConfigError("$.topside.component_id: equals the daemon's own "
                          "$.autopilot.source_system/source_component")


AUTO_DELAY_MIN_TICKS = 5
"""The shortest search range of "auto", in ticks between its bounds (the estimator needs more
than twice its 2-tick tolerance)."""


def _check_delay(c: ControllerConfig, rate: float) -> None:
    """A fixed delay's link count; "auto"'s controller and search range."""
    if c.assumed_delay_s != "auto":
        n, tau = c.n_predictors, ticks(c.assumed_delay_s, rate)
        if n and (tau == 0 or tau % n):
            raise ConfigError(f"$.controller.n_predictors: {n} does not divide τ = {tau} ticks "
                              f"({c.assumed_delay_s} s at {rate} Hz)")
        return
    if c.kind == "pid":
        return  # pid predicts nothing: no delay to follow, and "auto" (the default) is idle
    if c.n_predictors:
        raise ConfigError('$.controller.n_predictors: has no meaning with assumed_delay_s = '
                          '"auto"; leave it 0')
    low, high = round(c.delay_min_s * rate), round(c.delay_max_s * rate)
    if high - low <= AUTO_DELAY_MIN_TICKS - 1:
        raise ConfigError(f"$.controller.delay_max_s: the search range [{c.delay_min_s}, "
                          f"{c.delay_max_s}] s holds fewer than {AUTO_DELAY_MIN_TICKS + 1} "
                          f"ticks at {rate} Hz")
    if not c.delay_min_s <= c.delay_initial_s <= c.delay_max_s:
        raise ConfigError(f"$.controller.delay_initial_s: {c.delay_initial_s} s outside the "
                          f"search range [{c.delay_min_s}, {c.delay_max_s}] s")
    if round(c.delay_initial_s * rate) < 1:
        raise ConfigError(f"$.controller.delay_initial_s: {c.delay_initial_s} s is less than "
                          f"one tick at {rate} Hz (the predictors start at least one tick "
                          f"ahead)")


def check_setpoint(safety: SafetyConfig, x: float, y: float, z: float) -> str | None:
    """Why a set-point (local NED, m) is refused, or None: outside the geofence or depth range."""
    values = (x, y, z)
    if not all(math.isfinite(v) for v in values):
        return f"set-point {values} is not finite"
    if not safety.geofence_x_m[0] <= x <= safety.geofence_x_m[1]:
        return f"x = {x} m outside the geofence {list(safety.geofence_x_m)} m"
    if not safety.geofence_y_m[0] <= y <= safety.geofence_y_m[1]:
        return f"y = {y} m outside the geofence {list(safety.geofence_y_m)} m"
    if not 0.0 <= z <= safety.depth_max_m:
        return f"z = {z} m outside [0, {safety.depth_max_m}] m (depth_max_m)"
    return None


def check_yaw(yaw: float) -> str | None:
    """Why a set-point's yaw (rad) is refused, or None: not finite, or beyond ±YAW_MAX_RAD."""
    if not math.isfinite(yaw):
        return f"yaw {yaw} is not finite"
    if not -YAW_MAX_RAD <= yaw <= YAW_MAX_RAD:
        return f"yaw = {yaw} rad outside [-{YAW_MAX_RAD}, {YAW_MAX_RAD}] rad"
    return None


def dvl_limits(config: Config) -> DvlLimits:
    """The DVL decoders' plausibility limits ([dvl] plausible_*)."""
    dvl = config.dvl
    return DvlLimits(speed_mps=dvl.plausible_speed_mps, altitude_m=dvl.plausible_altitude_m,
                     position_m=dvl.plausible_position_m)


def model_path(config: Config) -> Path:
    """The model file the configuration names (the packaged default when empty)."""
    return Path(config.controller.model_file) if config.controller.model_file else PACKAGED_MODEL


# --- the effective configuration as TOML --------------------------------------------------------


def _toml_string(text: str) -> str:
    """A TOML basic string: JSON's escapes (quote, backslash, U+0000–U+001F) are TOML's too;
    other characters stay as they are (JSON's \\uXXXX surrogate pairs for characters beyond
    U+FFFF are not valid TOML), except DEL, which TOML wants escaped."""
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return _toml_string(value)
    if isinstance(value, tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML form for {value!r}")


def _dump_table(obj: Any, prefix: str, lines: list[str]) -> None:
    subtables, arrays = [], []
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            subtables.append((f.name, value))
        elif isinstance(value, tuple) and value and dataclasses.is_dataclass(value[0]):
            arrays.append((f.name, value))
        else:
            lines.append(f"{f.name} = {_toml_value(value)}")
    for name, items in arrays:
        for item in items:
            lines.append(f"\n[[{prefix}{name}]]")
            _dump_table(item, f"{prefix}{name}.", lines)
    for name, table in subtables:
        lines.append(f"\n[{prefix}{name}]")
        _dump_table(table, f"{prefix}{name}.", lines)


def dump_config(config: Config) -> str:
    """The effective configuration as TOML: every key, defaults filled in, mission inlined.
    parse_config(dump_config(c)) == c."""
    lines: list[str] = []
    _dump_table(config, "", lines)
    return "\n".join(lines) + "\n"


def config_text_and_hash(config: Config) -> tuple[str, str]:
    """The effective configuration text and its SHA-256 (hex), for the recording header."""
    text = dump_config(config)
    return text, hashlib.sha256(text.encode("utf-8")).hexdigest()


# --- the reference --------------------------------------------------------------------------------


def _sections(cls: type, prefix: str) -> list[tuple[str, type]]:
    out = [(prefix, cls)]
    hints = get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            out += _sections(tp, f"{prefix}.{f.name}" if prefix else f.name)
        elif get_origin(tp) is tuple and dataclasses.is_dataclass(get_args(tp)[0]):
            out += _sections(get_args(tp)[0], f"{prefix}.{f.name}[]")
    return out


def _default_text(f: dataclasses.Field) -> str:
    if f.default is not dataclasses.MISSING:
        return _toml_value(f.default) if f.default != () else "[]"
    return "(table)"


def reference_markdown() -> str:
    """The key reference of docs/configuration.md, generated from the field metadata."""
    parts = []
    for name, cls in _sections(Config, ""):
        hints = get_type_hints(cls)
        rows = [f"### `[{name}]`" if name else "### top level", "",
                (cls.__doc__ or "").split("\n\n")[0].replace("\n", " ").strip(), "",
                "| key | type | default | unit | range | meaning |", "|---|---|---|---|---|---|"]
        for f in dataclasses.fields(cls):
            tp = hints[f.name]
            if dataclasses.is_dataclass(tp):
                continue
            meta = f.metadata
            rng = meta.get("range")
            rng_text = f"{rng[0]} … {rng[1]}" if rng else ""
            doc = meta.get("doc", "").replace("|", "\\|")
            type_text = type_name(tp).replace("|", "\\|")
            rows.append(f"| `{f.name}` | {type_text} | `{_default_text(f)}` | "
                        f"{meta.get('unit', '')} | {rng_text} | {doc} |")
        parts.append("\n".join(rows))
    return "\n\n".join(parts) + "\n"
