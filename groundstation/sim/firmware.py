"""The simulated Crazyflie firmware: CRTP services, log/param TOCs, log blocks, the watchdog.

``SimFirmware.handle`` receives every uplink packet (already delayed by the link) and answers
exactly as the real firmware does, so cflib's connect sequence (link source, protocol version,
log reset + TOC, memories, param TOC + extended types + values) and every later request work
unchanged. ``SimFirmware.tick`` runs the parts of the stabilizer loop that decide what the
motors do: high-level commander pushes, the supervisor (watchdog, level-out, locked, crashed),
its setpoint override and the controller. Log blocks are sent from ``tick`` at their period.

The TOCs use the real firmware's group and variable names and types, so code written against
the simulator reads the same variables from a real Crazyflie.
"""

from __future__ import annotations

import logging
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

from cflib.utils.encoding import decompress_quaternion

from groundstation.frames import rpy_to_matrix
from groundstation.sim import protocol as P
from groundstation.sim.battery import Battery
from groundstation.sim.commander import (
    PRIORITY_CRTP,
    PRIORITY_LOWEST,
    Commander,
    HighLevelPlanner,
    PlannerState,
    hl_reply,
)
from groundstation.sim.console import Console
from groundstation.sim.controller import PidController
from groundstation.sim.drone import (
    G_MPS2,
    ControlOutput,
    ControlTarget,
    DroneBody,
    DroneModel,
    Estimate,
    null_target,
)
from groundstation.sim.estimator import OnboardEstimator
from groundstation.sim.memory import TRAJECTORY_MEMORY_SIZE, MemorySystem, NonVolatile
from groundstation.sim.schedule import Periodic
from groundstation.sim.settings import SimSettings
from groundstation.sim.stabilizer import Stabilizer
from groundstation.sim.supervisor import State, Supervisor
from groundstation.sim.toc import LogVar, ParamVar, build_log_toc, build_param_toc, toc_crc
from groundstation.sim.toc import coerce as _coerce

log = logging.getLogger(__name__)

SendFn = Callable[[int, bytes], bool]


@dataclass
class LogBlock:
    block_id: int
    ops: list[tuple[int, int]]  # (toc index, fetch type id)
    period_s: float = 0.1
    schedule: Periodic | None = None  # the moments it is sent; None while stopped

    def payload_size(self) -> int:
        return sum(P.LOG_TYPES[t][1] for _, t in self.ops)


class SimFirmware:
    """One Crazyflie's firmware state. Not thread-safe: the world thread owns it."""

    def __init__(
        self,
        settings: SimSettings,
        drone: DroneModel,
        estimator: OnboardEstimator,
        battery: Battery,
        send: SendFn,
        boot_time_s: float,
        rssi: Callable[[], float] = lambda: 45.0,
        connected: Callable[[], bool] = lambda: True,
        nonvolatile: NonVolatile | None = None,
    ):
        self.s = settings
        self.drone = drone
        self.estimator = estimator
        self.battery = battery
        self._send = send
        self._rssi = rssi
        self._connected = connected
        self.boot_time_s = boot_time_s
        self.nonvolatile = nonvolatile if nonvolatile is not None else NonVolatile()
        trajectory_memory = bytearray(TRAJECTORY_MEMORY_SIZE)
        self.memories = MemorySystem(self.nonvolatile, trajectory_memory)
        self.hl = HighLevelPlanner(trajectory_memory)
        self.commander = Commander(self.hl)
        self.commander.min_thrust = settings.thrust_min_rpyt
        self.commander.max_thrust = settings.thrust_max
        self.commander.setpoint = null_target(boot_time_s, source="boot")
        self.supervisor = Supervisor(auto_arm=True)
        self.stabilizer = Stabilizer(settings, self.supervisor, drone)
        self.target: ControlTarget = null_target()
        self.log_blocks: dict[int, LogBlock] = {}
        self.packets_in = 0
        self.bad_packets = 0
        self.packets_by_port: dict[int, int] = {}
        self.toc_requests: dict[tuple[int, int], int] = {}  # (port, TOC command) -> count
        self.console = Console(self.send)
        self._seen_transitions = 0
        self.log_toc = build_log_toc(self._bound_log_vars() + self._provided("toc_log_vars"))
        self.param_toc = build_param_toc(self._bound_params() + self._provided("toc_params"))
        for p in self.param_toc:  # what the EEPROM's parameter store holds survives reboots
            stored = self.nonvolatile.params.get(p.full_name)
            if p.persistent and stored is not None:
                p.stored = stored
                self._set_param(p, stored)
        self._param_by_name = {p.full_name: i for i, p in enumerate(self.param_toc)}
        self._dispatch = self._handlers()
        self.log_crc = toc_crc([(v.full_name, v.type_id) for v in self.log_toc])
        self.param_crc = toc_crc([(p.full_name, p.toc_type_byte) for p in self.param_toc])

    # ---- helpers ---------------------------------------------------------------------------

    @property
    def est(self) -> Estimate:
        return self.estimator.estimate

    def now_ms(self, now_s: float) -> int:
        return round((now_s - self.boot_time_s) * 1000.0)

    def send(self, port: int, channel: int, data: bytes) -> bool:
        return self._send(P.make_header(port, channel), bytes(data)[: P.MAX_DATA_SIZE])

    def param(self, full_name: str) -> ParamVar:
        try:
            return self.param_toc[self._param_by_name[full_name]]
        except KeyError:
            raise KeyError(f"simulated firmware has no parameter {full_name!r}") from None

    @property
    def controller(self) -> PidController:
        return self.stabilizer.controller

    @property
    def output(self) -> ControlOutput:
        return self.stabilizer.output

    def boot_hovering(self, now_s: float) -> None:
        """Start life as if the HL commander had taken off to the current pose."""
        e = self.estimator.update(self.drone.body, 1e-3)
        self.hl.hold(e.x, e.y, e.z, e.yaw_deg, now_s)
        target = self.hl.get_setpoint(now_s, e)
        if target is not None:
            self.commander.set_setpoint(target, PRIORITY_LOWEST, now_s)
            self.battery.step(self.drone.body.motor_force_n, 0.0, now_s)  # sag under hover load
            self.stabilizer.boot_hovering(now_s, target, e, self.battery.voltage_v)

    # ---- TOC contents ------------------------------------------------------------------------

    def _provided(self, hook: str) -> list[Any]:
        """TOC entries other simulator modules bind (``toc_log_vars()`` / ``toc_params()``)."""
        out: list[Any] = []
        # The stabilizer publishes its controller's, power distribution's and supervisor's.
        for provider in (self.stabilizer, self.battery, self.drone):
            fn = getattr(provider, hook, None)
            if callable(fn):
                out.extend(fn())
        return out

    def _bound_log_vars(self) -> list[LogVar]:
        """The log variables whose values the simulator knows (types come from the build)."""
        est = self.estimator
        F = P.LOG_FLOAT

        def e() -> Estimate:
            return self.estimator.estimate

        def b() -> DroneBody:
            return self.drone.body

        def t() -> ControlTarget:
            return self.target

        def legacy(deg: float) -> float:
            return -deg

        def quat(i: int) -> Callable[[], float]:
            return lambda: _quaternion(e().roll_deg, e().pitch_deg, e().yaw_deg)[i]

        def ext(i: int) -> Callable[[], float]:
            return lambda: (est.last_external or (0.0, 0.0, 0.0))[i]

        def ext_quat(i: int) -> Callable[[], float]:
            return lambda: (est.last_external_quat or (0.0, 0.0, 0.0, 1.0))[i]

        def body_velocity(i: int) -> Callable[[], float]:
            def get() -> float:
                v = e()
                yaw = math.radians(v.yaw_deg)
                c, sn = math.cos(yaw), math.sin(yaw)
                return (c * v.vx + sn * v.vy, -sn * v.vx + c * v.vy, v.vz)[i]

            return get

        def loc_tick() -> float:
            if est.last_external_s is None:
                return 0.0
            return round((est.last_external_s - self.boot_time_s) * 1000.0) & 0xFFFF

        def mode(axis: str) -> Callable[[], float]:
            return lambda: int(getattr(t(), f"mode_{axis}"))

        flow = self.s.estimator == "flow"
        v: list[LogVar] = [
            LogVar("stateEstimate", "x", F, lambda: e().x),
            LogVar("stateEstimate", "y", F, lambda: e().y),
            LogVar("stateEstimate", "z", F, lambda: e().z),
            LogVar("stateEstimate", "vx", F, lambda: e().vx),
            LogVar("stateEstimate", "vy", F, lambda: e().vy),
            LogVar("stateEstimate", "vz", F, lambda: e().vz),
            LogVar("stateEstimate", "ax", F, lambda: b().ax / G_MPS2),
            LogVar("stateEstimate", "ay", F, lambda: b().ay / G_MPS2),
            LogVar("stateEstimate", "az", F, lambda: b().az / G_MPS2),
            LogVar("stateEstimate", "roll", F, lambda: e().roll_deg),
            LogVar("stateEstimate", "pitch", F, lambda: legacy(e().pitch_deg)),
            LogVar("stateEstimate", "yaw", F, lambda: e().yaw_deg),
            LogVar("stateEstimate", "qx", F, quat(0)),
            LogVar("stateEstimate", "qy", F, quat(1)),
            LogVar("stateEstimate", "qz", F, quat(2)),
            LogVar("stateEstimate", "qw", F, quat(3)),
            LogVar("stateEstimateZ", "x", F, lambda: e().x * 1000),
            LogVar("stateEstimateZ", "y", F, lambda: e().y * 1000),
            LogVar("stateEstimateZ", "z", F, lambda: e().z * 1000),
            LogVar("stateEstimateZ", "vx", F, lambda: e().vx * 1000),
            LogVar("stateEstimateZ", "vy", F, lambda: e().vy * 1000),
            LogVar("stateEstimateZ", "vz", F, lambda: e().vz * 1000),
            LogVar("stateEstimateZ", "ax", F, lambda: b().ax * 1000),
            LogVar("stateEstimateZ", "ay", F, lambda: b().ay * 1000),
            LogVar("stateEstimateZ", "az", F, lambda: (b().az + G_MPS2) * 1000),
            LogVar(
                "stateEstimateZ", "rateRoll", F, lambda: b().roll_rate_dps * 1000 * math.pi / 180
            ),
            LogVar(
                "stateEstimateZ", "ratePitch", F, lambda: -b().pitch_rate_dps * 1000 * math.pi / 180
            ),
            LogVar("stateEstimateZ", "rateYaw", F, lambda: b().yaw_rate_dps * 1000 * math.pi / 180),
            LogVar("kalman", "stateX", F, lambda: e().x),
            LogVar("kalman", "stateY", F, lambda: e().y),
            LogVar("kalman", "stateZ", F, lambda: e().z),
            LogVar("kalman", "statePX", F, body_velocity(0)),
            LogVar("kalman", "statePY", F, body_velocity(1)),
            LogVar("kalman", "statePZ", F, body_velocity(2)),
            LogVar("kalman", "varX", F, lambda: est.variance(0)),
            LogVar("kalman", "varY", F, lambda: est.variance(1)),
            LogVar("kalman", "varZ", F, lambda: est.variance(2)),
            LogVar("kalman", "varPX", F, lambda: est.variance(0)),
            LogVar("kalman", "varPY", F, lambda: est.variance(1)),
            LogVar("kalman", "varPZ", F, lambda: est.variance(2)),
            LogVar("kalman", "q0", F, quat(3)),
            LogVar("kalman", "q1", F, quat(0)),
            LogVar("kalman", "q2", F, quat(1)),
            LogVar("kalman", "q3", F, quat(2)),
            LogVar("stabilizer", "roll", F, lambda: e().roll_deg),
            LogVar("stabilizer", "pitch", F, lambda: legacy(e().pitch_deg)),
            LogVar("stabilizer", "yaw", F, lambda: e().yaw_deg),
            LogVar("stabilizer", "thrust", F, lambda: self.output.thrust),
            LogVar("ctrltarget", "x", F, lambda: t().x),
            LogVar("ctrltarget", "y", F, lambda: t().y),
            LogVar("ctrltarget", "z", F, lambda: t().z),
            LogVar("ctrltarget", "vx", F, lambda: t().vx),
            LogVar("ctrltarget", "vy", F, lambda: t().vy),
            LogVar("ctrltarget", "vz", F, lambda: t().vz),
            LogVar("ctrltarget", "ax", F, lambda: t().ax),
            LogVar("ctrltarget", "ay", F, lambda: t().ay),
            LogVar("ctrltarget", "az", F, lambda: t().az),
            LogVar("ctrltarget", "roll", F, lambda: self.output.roll_deg),
            LogVar("ctrltarget", "pitch", F, lambda: legacy(self.output.pitch_deg)),
            LogVar("ctrltarget", "yaw", F, lambda: t().yaw_deg),
            LogVar("ctrltarget", "thrust", F, lambda: t().thrust),
            *(LogVar("ctrltarget", f"mode_{a}", F, mode(a)) for a in ("x", "y", "z")),
            *(LogVar("ctrltarget", f"mode_{a}", F, mode(a)) for a in ("roll", "pitch", "yaw")),
            LogVar("pm", "vbat", F, lambda: self.battery.voltage_v),
            LogVar("pm", "vbatMV", F, lambda: self.battery.voltage_v * 1000),
            LogVar("pm", "state", F, lambda: self.battery.state),
            LogVar("pm", "batteryLevel", F, lambda: self.battery.level_pct),
            LogVar("pm", "temp", F, lambda: 25.0),
            LogVar("supervisor", "info", F, self.supervisor_info),
            LogVar("radio", "rssi", F, lambda: self._rssi()),
            LogVar("radio", "isConnected", F, lambda: int(self._connected())),
            LogVar("acc", "x", F, lambda: self._acc_body()[0]),
            LogVar("acc", "y", F, lambda: self._acc_body()[1]),
            LogVar("acc", "z", F, lambda: self._acc_body()[2]),
            LogVar("gyro", "x", F, lambda: b().roll_rate_dps),
            LogVar("gyro", "y", F, lambda: b().pitch_rate_dps),
            LogVar("gyro", "z", F, lambda: b().yaw_rate_dps),
            LogVar("baro", "asl", F, lambda: b().z),
            LogVar("baro", "temp", F, lambda: 25.0),
            LogVar("baro", "pressure", F, lambda: 1013.25 * (1 - 2.25577e-5 * b().z) ** 5.25588),
            LogVar("locSrv", "x", F, ext(0)),
            LogVar("locSrv", "y", F, ext(1)),
            LogVar("locSrv", "z", F, ext(2)),
            *(LogVar("locSrv", q, F, ext_quat(i)) for i, q in enumerate(("qx", "qy", "qz", "qw"))),
            LogVar("locSrvZ", "tick", F, loc_tick),
            LogVar("ext_pos", "X", F, ext(0)),
            LogVar("ext_pos", "Y", F, ext(1)),
            LogVar("ext_pos", "Z", F, ext(2)),
            LogVar("memTst", "errCntW", F, lambda: self.memories.tester.write_errors),
        ]
        if flow:  # a flow deck measures height; without one range.zrange stays 0
            v.append(LogVar("range", "zrange", F, lambda: max(0.0, b().z) * 1000))
        return v

    def _bound_params(self) -> list[ParamVar]:
        """Parameters the simulator acts on, or whose value it knows."""
        s = self.s
        U8, U16, U32, F = P.PARAM_UINT8, P.PARAM_UINT16, P.PARAM_UINT32, P.PARAM_FLOAT
        cmd, bat, est = self.commander, self.battery, self.estimator

        def reset_estimation(v: float) -> None:
            if v:
                self.reset_estimator()

        def initial(i: int) -> Callable[[float], None]:
            def set_initial(v: float) -> None:
                values = list(est.initial)
                values[i] = v
                est.initial = (values[0], values[1], values[2], values[3])

            return set_initial

        def group_mask(v: float) -> None:
            self.hl.group_mask = int(v)

        def ext_std(v: float) -> None:
            if v > 0:
                est.ext_std_m = v

        return [
            ParamVar("commander", "enHighLevel", U8, 0),
            ParamVar("stabilizer", "estimator", U8, 2),
            ParamVar("stabilizer", "controller", U8, 1),
            ParamVar("flightmode", "yawMode", U8, 2),
            ParamVar(
                "flightmode",
                "stabModeRoll",
                U8,
                1,
                on_set=lambda v: setattr(cmd.rpyt_modes, "roll", int(v)),
            ),
            ParamVar(
                "flightmode",
                "stabModePitch",
                U8,
                1,
                on_set=lambda v: setattr(cmd.rpyt_modes, "pitch", int(v)),
            ),
            ParamVar(
                "flightmode",
                "stabModeYaw",
                U8,
                0,
                on_set=lambda v: setattr(cmd.rpyt_modes, "yaw", int(v)),
            ),
            ParamVar(
                "pm",
                "lowVoltage",
                F,
                s.low_voltage_v,
                on_set=lambda v: setattr(bat, "low_voltage_v", v),
            ),
            ParamVar(
                "pm",
                "criticalLowVoltage",
                F,
                s.critical_voltage_v,
                on_set=lambda v: setattr(bat, "critical_voltage_v", v),
            ),
            ParamVar("kalman", "resetEstimation", U8, 0, on_set=reset_estimation),
            *(
                ParamVar("kalman", f"initial{a}", F, 0.0, on_set=initial(i))
                for i, a in enumerate("XYZ")
            ),
            ParamVar("kalman", "initialYaw", F, 0.0, on_set=initial(3)),
            ParamVar("locSrv", "extPosStdDev", F, 0.01, on_set=ext_std),
            ParamVar(
                "hlCommander",
                "vtoff",
                F,
                0.5,
                on_set=lambda v: setattr(self.hl, "takeoff_velocity_mps", v),
            ),
            ParamVar(
                "hlCommander",
                "vland",
                F,
                0.5,
                on_set=lambda v: setattr(self.hl, "landing_velocity_mps", v),
            ),
            ParamVar("hlCommander", "groupmask", U8, 0, on_set=group_mask),
            ParamVar("led", "bitmask", U8, 0),
            ParamVar("deck", "bcFlow2", U8, 1 if s.estimator == "flow" else 0, readonly=True),
            ParamVar("deck", "bcZRanger2", U8, 0, readonly=True),
            ParamVar("firmware", "revision0", U32, 0x51A0F1E0, readonly=True),
            ParamVar("firmware", "revision1", U16, 0, readonly=True),
            ParamVar("firmware", "modified", U8, 0, readonly=True),
            ParamVar("cpu", "flash", U16, 1024, readonly=True),
            ParamVar("system", "selftestPassed", P.PARAM_INT8, 1, readonly=True),
            ParamVar("ring", "effect", U8, 6, persistent=True),
        ]

    def reset_estimator(self) -> None:
        """kalman.resetEstimation: restart the estimate (at kalman.initial*), as the firmware."""
        self.estimator.reset(self.drone.body)
        self.param("kalman.resetEstimation").value = 0

    # ---- packet dispatch -----------------------------------------------------------------------

    def handle(self, header: int, data: bytes, now_s: float) -> None:
        port, channel = P.split_header(header)
        self.packets_in += 1
        self.packets_by_port[port] = self.packets_by_port.get(port, 0) + 1
        try:
            handler = self._dispatch.get(port)
            if handler is not None:
                handler(channel, bytes(data), now_s)
        except (P.ProtocolError, struct.error, IndexError) as exc:
            # The real firmware ignores malformed packets; count them so tests can see them.
            self.bad_packets += 1
            log.debug(
                "sim firmware: dropped malformed packet on port %d ch %d: %s", port, channel, exc
            )

    def _handlers(self) -> dict[int, Callable[[int, bytes, float], None]]:
        return {
            P.Port.LINKCTRL: self._on_linkctrl,
            P.Port.PLATFORM: self._on_platform,
            P.Port.LOGGING: self._on_logging,
            P.Port.PARAM: self._on_param,
            P.Port.MEM: self._on_mem,
            P.Port.COMMANDER: self._on_rpyt,
            P.Port.COMMANDER_GENERIC: self._on_generic,
            P.Port.SETPOINT_HL: self._on_hl,
            P.Port.SUPERVISOR: self._on_supervisor,
            P.Port.LOCALIZATION: self._on_localization,
        }

    def _on_linkctrl(self, ch: int, data: bytes, now_s: float) -> None:
        if ch == P.LINK_ECHO:
            self.send(P.Port.LINKCTRL, P.LINK_ECHO, data)
        elif ch == P.LINK_SOURCE:
            self.send(P.Port.LINKCTRL, P.LINK_SOURCE, P.LINK_SOURCE_MAGIC)

    def _on_platform(self, ch: int, data: bytes, now_s: float) -> None:
        if ch == P.PLATFORM_VERSION and data:
            cmd = data[0]
            if cmd == P.VERSION_GET_PROTOCOL:
                self.send(P.Port.PLATFORM, ch, bytes([cmd, P.PROTOCOL_VERSION]))
            elif cmd == P.VERSION_GET_FIRMWARE:
                self.send(P.Port.PLATFORM, ch, bytes([cmd]) + P.FIRMWARE_VERSION.encode())
            elif cmd == P.VERSION_GET_DEVICE_TYPE:
                self.send(P.Port.PLATFORM, ch, bytes([cmd]) + P.DEVICE_TYPE_NAME.encode())
        elif ch == P.PLATFORM_COMMAND and data:
            cmd = data[0]
            if cmd == P.PLATFORM_REQUEST_ARMING and len(data) >= 2:
                self.supervisor.request_arming(bool(data[1]))
            elif cmd == P.PLATFORM_REQUEST_CRASH_RECOVERY:
                self.supervisor.request_crash_recovery()

    # -- TOC (shared by log and param) --

    def _on_toc(
        self, port: int, data: bytes, items: list[tuple[int, str, str]], crc: int, extra: bytes
    ) -> None:
        cmd = data[0]
        n = len(items)
        self.toc_requests[(int(port), cmd)] = self.toc_requests.get((int(port), cmd), 0) + 1
        if cmd == P.TOC_INFO_V2:
            self.send(port, P.TOC_CHANNEL, struct.pack("<BHI", cmd, n, crc) + extra)
        elif cmd == P.TOC_INFO_V1:
            self.send(port, P.TOC_CHANNEL, struct.pack("<BBI", cmd, min(n, 255), crc) + extra)
        elif cmd == P.TOC_ITEM_V2:
            (index,) = P.unpack("<H", data[1:], "TOC item request")
            if index < n:
                type_byte, group, name = items[index]
                self.send(
                    port,
                    P.TOC_CHANNEL,
                    struct.pack("<BHB", cmd, index, type_byte) + P.pack_toc_name(group, name),
                )
        elif cmd == P.TOC_ELEMENT_V1:
            index = data[1]
            if index < n:
                type_byte, group, name = items[index]
                self.send(
                    port,
                    P.TOC_CHANNEL,
                    struct.pack("<BBB", cmd, index, type_byte) + P.pack_toc_name(group, name),
                )

    # -- logging --

    def _on_logging(self, ch: int, data: bytes, now_s: float) -> None:
        if not data:
            return
        if ch == P.TOC_CHANNEL:
            items = [(v.type_id, v.group, v.name) for v in self.log_toc]
            extra = bytes([P.LOG_MAX_BLOCKS, P.LOG_MAX_OPS])
            self._on_toc(P.Port.LOGGING, data, items, self.log_crc, extra)
            return
        if ch != P.LOG_CH_SETTINGS:
            return
        cmd = data[0]

        def reply(block_id: int, err: int) -> None:
            self.send(P.Port.LOGGING, P.LOG_CH_SETTINGS, bytes([cmd, block_id, err]))

        if cmd == P.LOG_RESET:
            self.log_blocks.clear()
            reply(0, 0)
            return
        block_id = data[1]
        if cmd in (
            P.LOG_CREATE_BLOCK,
            P.LOG_CREATE_BLOCK_V2,
            P.LOG_APPEND_BLOCK,
            P.LOG_APPEND_BLOCK_V2,
        ):
            v2 = cmd in (P.LOG_CREATE_BLOCK_V2, P.LOG_APPEND_BLOCK_V2)
            create = cmd in (P.LOG_CREATE_BLOCK, P.LOG_CREATE_BLOCK_V2)
            reply(block_id, self._create_or_append(block_id, data[2:], v2, create))
        elif cmd == P.LOG_START:
            block = self.log_blocks.get(block_id)
            if block is None:
                reply(block_id, P.ENOENT)
                return
            period_10ms = data[2] if len(data) > 2 else 10
            block.period_s = max(1, period_10ms) * 0.01
            block.schedule = Periodic(block.period_s, now_s + block.period_s)
            reply(block_id, 0)
        elif cmd == P.LOG_STOP:
            block = self.log_blocks.get(block_id)
            if block is None:
                reply(block_id, P.ENOENT)
                return
            block.schedule = None
            reply(block_id, 0)
        elif cmd == P.LOG_DELETE_BLOCK:
            err = 0 if self.log_blocks.pop(block_id, None) is not None else P.ENOENT
            reply(block_id, err)
        else:
            reply(block_id, P.ENOEXEC)

    def _create_or_append(self, block_id: int, body: bytes, v2: bool, create: bool) -> int:
        if create:
            if block_id in self.log_blocks:
                return P.EEXIST
            if len(self.log_blocks) >= P.LOG_MAX_BLOCKS:
                return P.ENOMEM
            block = LogBlock(block_id, [])
        else:
            existing = self.log_blocks.get(block_id)
            if existing is None:
                return P.ENOENT
            block = existing
        step = 3 if v2 else 2
        ops: list[tuple[int, int]] = []
        for i in range(0, len(body) - step + 1, step):
            type_byte = body[i]
            index = body[i + 1] | (body[i + 2] << 8) if v2 else body[i + 1]
            fetch = type_byte & 0x0F
            if index >= len(self.log_toc) or fetch not in P.LOG_TYPES:
                return P.ENOENT
            ops.append((index, fetch))
        total_ops = sum(len(b.ops) for b in self.log_blocks.values()) + len(ops)
        if total_ops > P.LOG_MAX_OPS:
            return P.ENOMEM
        candidate = LogBlock(block_id, block.ops + ops)
        if candidate.payload_size() > P.LOG_MAX_PAYLOAD:
            return P.E2BIG
        block.ops = candidate.ops
        self.log_blocks[block_id] = block
        return 0

    def _emit_logs(self, now_s: float) -> None:
        for block in self.log_blocks.values():
            if block.schedule is None or not block.schedule.take(now_s):
                continue
            ts = self.now_ms(now_s) & 0xFFFFFF
            out = bytearray([block.block_id, ts & 0xFF, (ts >> 8) & 0xFF, (ts >> 16) & 0xFF])
            for index, fetch in block.ops:
                code = P.LOG_TYPES[fetch][0]
                out += struct.pack("<" + code, _coerce(fetch, self.log_toc[index].getter()))
            self.send(P.Port.LOGGING, P.LOG_CH_DATA, bytes(out))

    # -- params --

    def _on_param(self, ch: int, data: bytes, now_s: float) -> None:
        if ch == P.TOC_CHANNEL:
            if data:
                items = [(p.toc_type_byte, p.group, p.name) for p in self.param_toc]
                self._on_toc(P.Port.PARAM, data, items, self.param_crc, b"")
            return
        if ch == P.PARAM_CH_READ:
            (index,) = P.unpack("<H", data, "param read")
            if index >= len(self.param_toc):
                self.send(P.Port.PARAM, ch, struct.pack("<HB", index, P.ENOENT))
                return
            self.send(P.Port.PARAM, ch, struct.pack("<HB", index, 0) + self.param_toc[index].pack())
        elif ch == P.PARAM_CH_WRITE:
            (index,) = P.unpack("<H", data, "param write")
            if index >= len(self.param_toc):
                self.send(P.Port.PARAM, ch, struct.pack("<HB", index, P.ENOENT))
                return
            p = self.param_toc[index]
            (value,) = P.unpack(
                "<" + P.PARAM_TYPES[p.type_id], data[2:], f"param write {p.full_name}"
            )
            self._set_param(p, value)
            self.send(P.Port.PARAM, ch, struct.pack("<H", index) + p.pack())
        elif ch == P.PARAM_CH_MISC and data:
            self._on_param_misc(data, now_s)

    def _set_param(self, p: ParamVar, value: float) -> None:
        if p.readonly:
            return
        p.value = _coerce(p.type_id, value)
        if p.on_set is not None:
            p.on_set(p.value)

    def _on_param_misc(self, data: bytes, now_s: float) -> None:
        cmd = data[0]
        if cmd == P.MISC_SETBYNAME:
            group, name = P.parse_toc_name(data[1:])
            offset = 1 + len(group) + 1 + len(name) + 1
            type_id = data[offset]
            index = self._param_by_name.get(f"{group}.{name}")
            err = P.ENOENT
            if index is not None:
                p = self.param_toc[index]
                if p.readonly or type_id != p.type_id:
                    err = P.EINVAL
                else:
                    (value,) = P.unpack(
                        "<" + P.PARAM_TYPES[type_id], data[offset + 1 :], "param set by name"
                    )
                    self._set_param(p, value)
                    err = 0
            self.send(P.Port.PARAM, P.PARAM_CH_MISC, bytes(data[:offset]) + bytes([err]))
            return
        (index,) = P.unpack("<H", data[1:], "param misc")
        head = struct.pack("<BH", cmd, index)
        if index >= len(self.param_toc):
            self.send(P.Port.PARAM, P.PARAM_CH_MISC, head + bytes([P.ENOENT]))
            return
        p = self.param_toc[index]
        if cmd in (P.MISC_GET_EXTENDED_TYPE_V2, P.MISC_GET_EXTENDED_TYPE):
            ext = P.PARAM_EXTENDED_PERSISTENT if p.persistent else 0
            body = bytes([0, ext]) if cmd == P.MISC_GET_EXTENDED_TYPE_V2 else bytes([ext])
            self.send(P.Port.PARAM, P.PARAM_CH_MISC, head + body)
        elif cmd in (P.MISC_GET_DEFAULT_VALUE_V2, P.MISC_GET_DEFAULT_VALUE):
            value = struct.pack("<" + P.PARAM_TYPES[p.type_id], _coerce(p.type_id, p.default))
            body = bytes([0]) + value if cmd == P.MISC_GET_DEFAULT_VALUE_V2 else value
            self.send(P.Port.PARAM, P.PARAM_CH_MISC, head + body)
        elif cmd == P.MISC_PERSISTENT_STORE:
            ok = p.persistent
            if ok:
                p.stored = p.value
                self.nonvolatile.params[p.full_name] = p.value
            self.send(P.Port.PARAM, P.PARAM_CH_MISC, head + bytes([0 if ok else P.ENOENT]))
        elif cmd == P.MISC_PERSISTENT_CLEAR:
            ok = p.persistent
            if ok:
                p.stored = None
                self.nonvolatile.params.pop(p.full_name, None)
            self.send(P.Port.PARAM, P.PARAM_CH_MISC, head + bytes([0 if ok else P.ENOENT]))
        elif cmd == P.MISC_PERSISTENT_GET_STATE:
            if not p.persistent:
                self.send(P.Port.PARAM, P.PARAM_CH_MISC, head + bytes([P.ENOENT]))
                return
            code = "<" + P.PARAM_TYPES[p.type_id]
            body = bytes([1 if p.stored is not None else 0]) + struct.pack(
                code, _coerce(p.type_id, p.default)
            )
            if p.stored is not None:
                body += struct.pack(code, _coerce(p.type_id, p.stored))
            self.send(P.Port.PARAM, P.PARAM_CH_MISC, head + body)

    # -- memories --

    def _on_mem(self, ch: int, data: bytes, now_s: float) -> None:
        reply = self.memories.handle(ch, data)
        if reply is not None:
            self.send(P.Port.MEM, ch, reply)

    # -- commanders --

    def _on_rpyt(self, ch: int, data: bytes, now_s: float) -> None:
        if ch == 0:
            self.commander.set_setpoint(self.commander.decode_rpyt(data), PRIORITY_CRTP, now_s)

    def _on_generic(self, ch: int, data: bytes, now_s: float) -> None:
        if ch == P.GENERIC_CH_SETPOINT:
            self.commander.set_setpoint(self.commander.decode_generic(data), PRIORITY_CRTP, now_s)
        elif ch == P.GENERIC_CH_META and data and data[0] == P.META_NOTIFY_SETPOINT_STOP:
            (remain_ms,) = P.unpack("<I", data[1:], "notify setpoint stop")
            self.commander.notify_setpoints_stop(remain_ms, now_s, self.est)

    def _on_hl(self, ch: int, data: bytes, now_s: float) -> None:
        result = self.hl.handle(data, now_s)
        if data and data[0] == P.HL_SET_GROUP_MASK:  # the parameter shows the same mask
            self.param("hlCommander.groupmask").value = self.hl.group_mask
        self.send(P.Port.SETPOINT_HL, ch, hl_reply(data, result))

    def _on_supervisor(self, ch: int, data: bytes, now_s: float) -> None:
        if not data:
            return
        cmd, sup = data[0], self.supervisor
        if ch == P.SUPERVISOR_CH_INFO:
            bits = self.supervisor_info()
            if cmd == P.SUP_INFO_GET_BITFIELD:
                self.send(P.Port.SUPERVISOR, ch, struct.pack("<BH", cmd | P.SUP_RESPONSE, bits))
            elif 0x01 <= cmd <= 0x0B:
                self.send(
                    P.Port.SUPERVISOR, ch, bytes([cmd | P.SUP_RESPONSE, (bits >> (cmd - 1)) & 1])
                )
        elif ch == P.SUPERVISOR_CH_COMMAND:
            if cmd == P.SUP_CMD_ARM and len(data) >= 2:
                ok = sup.request_arming(bool(data[1]))
                self.send(
                    P.Port.SUPERVISOR, ch, bytes([cmd | P.SUP_RESPONSE, int(ok), int(sup.armed)])
                )
            elif cmd == P.SUP_CMD_RECOVER:
                ok = sup.request_crash_recovery()
                self.send(
                    P.Port.SUPERVISOR,
                    ch,
                    bytes([cmd | P.SUP_RESPONSE, int(ok), int(not sup.is_crashed)]),
                )
            elif cmd == P.SUP_CMD_EMERGENCY_STOP:
                sup.request_emergency_stop()
            elif cmd == P.SUP_CMD_EMERGENCY_STOP_WATCHDOG:
                sup.notify_emergency_stop_watchdog(now_s)

    def _on_localization(self, ch: int, data: bytes, now_s: float) -> None:
        est = self.estimator
        if ch == P.LOC_CH_POSITION:  # cf.extpos.send_extpos
            x, y, z = P.unpack("<fff", data, "external position")
            est.external_position(x, y, z)
            return
        if ch == P.LOC_CH_POSITION_PACKED:  # items for several drones: ours by address byte
            for i in range(0, len(data) - 6, 7):
                ident, x, y, z = struct.unpack_from("<Bhhh", data, i)
                if ident == P.RADIO_ADDRESS_LAST_BYTE:
                    est.external_position(x / 1000, y / 1000, z / 1000)
            return
        if ch != P.LOC_CH_GENERIC or not data:
            return
        if data[0] == P.LOC_EXT_POSE:  # cf.extpos.send_extpose
            x, y, z, qx, qy, qz, qw = P.unpack("<7f", data[1:], "external pose")
            est.external_pose(x, y, z, (qx, qy, qz, qw))
        elif data[0] == P.LOC_EXT_POSE_PACKED:
            for i in range(1, len(data) - 10, 11):
                ident, x, y, z, q = struct.unpack_from("<BhhhI", data, i)
                if ident == P.RADIO_ADDRESS_LAST_BYTE:
                    est.external_pose(x / 1000, y / 1000, z / 1000, decompress_quaternion(q))
        elif data[0] == P.LOC_EMERGENCY_STOP:
            self.supervisor.request_emergency_stop()
        elif data[0] == P.LOC_EMERGENCY_STOP_WATCHDOG:
            self.supervisor.notify_emergency_stop_watchdog(now_s)

    def _acc_body(self) -> tuple[float, float, float]:
        """Accelerometer reading (specific force in the body frame, g)."""
        b = self.drone.body
        rot = rpy_to_matrix(b.roll_deg, b.pitch_deg, b.yaw_deg)
        f = rot.T @ [b.ax / G_MPS2, b.ay / G_MPS2, b.az / G_MPS2 + 1.0]
        return float(f[0]), float(f[1]), float(f[2])

    def supervisor_info(self) -> int:
        hl = self.hl
        return self.supervisor.info_bitfield(
            hl_active=hl.state in (PlannerState.FLYING, PlannerState.LANDING),
            hl_finished=hl.finished,
            hl_disabled=hl.state == PlannerState.DISABLED,
        )

    # ---- the stabilizer loop ---------------------------------------------------------------------

    def tick(self, now_s: float, dt: float) -> list[int]:
        """One physics step of the stabilizer loop: HL push, supervisor, override, controller,
        power distribution (``sim/stabilizer.py``). Returns the motors' PWM ratios."""
        est = self.est
        can_fly = self.supervisor.can_fly
        self.hl.block(not can_fly)  # crtpCommanderBlock(!canFly)
        if can_fly:  # the HL commander only pushes while flying is allowed
            hl_setpoint = self.hl.get_setpoint(now_s, est)
            if hl_setpoint is not None:
                self.commander.set_setpoint(hl_setpoint, PRIORITY_LOWEST, now_s)
        pwm = self.stabilizer.step(
            now_s,
            dt,
            self.commander.setpoint,
            est,
            self.battery.voltage_v,
            battery_shutdown=self.battery.state == 4,
        )
        self.target = self.stabilizer.target
        if len(self.supervisor.transitions) != self._seen_transitions:
            self._print_supervisor_events()
        self._emit_logs(now_s)
        return pwm

    #: What the firmware's supervisor prints when it enters a state (supervisor.c).
    SUPERVISOR_TEXT: ClassVar[dict[State, str]] = {
        State.EXCEPT_FREE_FALL: "free falling!\n",
        State.LOCKED: "Locked, reboot required\n",
        State.CRASHED: "Crashed, recovery required\n",
    }

    def _print_supervisor_events(self) -> None:
        transitions = self.supervisor.transitions
        for _, _previous, new in transitions[self._seen_transitions :]:
            text = self.SUPERVISOR_TEXT.get(new)
            if text is not None:
                self.console.print("SUP", text)
        self._seen_transitions = len(transitions)

    def print_boot_banner(self) -> None:
        """What the firmware prints while it boots (seen by a client connected during a reboot)."""
        for text in (
            "----------------------------\n",
            "Crazyflie 2.1 is up and running!\n",
            f"Production release {P.FIRMWARE_VERSION}\n",
            "I am 0x0000000000000000DEADBEEF and I have 1024KB of flash!\n",
        ):
            self.console.print("SYS", text)
        self.console.print("DECK_CORE", "0 deck(s) found\n")
        self.console.print("SYS", "Self test passed!\n")


def _quaternion(
    roll_deg: float, pitch_deg: float, yaw_deg: float
) -> tuple[float, float, float, float]:
    r, p, y = (math.radians(a) / 2 for a in (roll_deg, pitch_deg, yaw_deg))
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
    )
    qw = cr * cp * cy + sr * sp * sy
    qx = sr * cp * cy - cr * sp * sy
    qy = cr * sp * cy + sr * cp * sy
    qz = cr * cp * sy - sr * sp * cy
    return qx, qy, qz, qw
