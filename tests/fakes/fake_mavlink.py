"""A fake MAVLink copter over UDP (MAVLink 2, common dialect): a protocol-level test peer for the bridge.

It binds ``127.0.0.1:PORT`` (the bridge connects with ``udpout:127.0.0.1:PORT``) and replies to whoever wrote
last. It sends HEARTBEAT at 1 Hz (ArduPilot copter, armed flag in ``base_mode``), LOCAL_POSITION_NED at 50 Hz
and EXTENDED_SYS_STATE (landed state) at 5 Hz; answers COMMAND_LONG DO_SET_MODE / COMPONENT_ARM_DISARM /
NAV_TAKEOFF / NAV_LAND with COMMAND_ACK; follows SET_POSITION_TARGET_LOCAL_NED (type_mask honoured) with
the second-order dynamics of ``dynamics.py`` (shared with the fake Crazyflie), in NED.

Behaviours for fault tests: ``normal``; ``silent`` (never answers); ``garbage`` (answers with random bytes and
corrupted frames, never a valid message); ``dropout:T`` (goes silent T s after take-off);
``dropout_moved:D`` (silent once D m from where it took off); ``refuse_arm``.

Run several from the command line: ``python tests/fakes/fake_mavlink.py --port 14600 --port 14601 ...``.
"""

from __future__ import annotations

import argparse
import math
import os
import random
import socket
import threading
import time
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mav

try:
    from .dynamics import SIM_HZ, follow_setpoint, stop_at_floor
except ImportError:  # run as a script: python tests/fakes/fake_mavlink.py
    from dynamics import SIM_HZ, follow_setpoint, stop_at_floor  # type: ignore[no-redef]

POS_HZ = 50.0
CLIMB_MPS, LAND_MPS = 0.6, 0.5


class _Out:
    """File-like object for pymavlink's MAVLink: writes to the peer address."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.peer: tuple[str, int] | None = None

    def write(self, buf: bytes) -> None:
        if self.peer is not None:
            try:
                self.sock.sendto(buf, self.peer)
            except OSError:
                pass


class FakeMavlinkVehicle:
    """One fake copter on a UDP port; `start()` runs it on a thread, `stop()` ends it."""

    def __init__(
        self,
        port: int,
        start_enu: tuple[float, float, float] = (0.0, 0.0, 0.0),
        behaviour: str = "normal",
        system_id: int = 1,
        seed: int = 0,
    ) -> None:
        self.port = port
        self.behaviour = behaviour
        self.system_id = system_id
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.005)
        self.out = _Out(self.sock)
        self.mav = mav.MAVLink(self.out, srcSystem=system_id, srcComponent=1)
        e = np.asarray(start_enu, dtype=np.float64)
        self.p = np.array([e[1], e[0], -e[2]])  # NED
        self.v = np.zeros(3)
        self.p_sp: np.ndarray | None = None
        self.v_sp = np.zeros(3)
        self.a_sp = np.zeros(3)
        self.armed = False
        self.mode = 0
        self.airborne = False
        self.landing = False
        self.takeoff_z: float | None = None  # NED z target
        self.t_takeoff: float | None = None
        self.xy_takeoff: np.ndarray | None = None
        self.dropped = False
        self.rng = random.Random(seed)
        self.setpoints = 0
        self.commands: list[int] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"fake-mav-{port}", daemon=True)
        self._boot = time.monotonic()

    # -------------------------------------------------------------- lifecycle
    def start(self) -> FakeMavlinkVehicle:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()

    @property
    def position_enu(self) -> np.ndarray:
        return np.array([self.p[1], self.p[0], -self.p[2]])

    def _silent(self) -> bool:
        if self.behaviour == "silent":
            return True
        if self.behaviour.startswith("dropout:") and self.t_takeoff is not None:
            return time.monotonic() - self.t_takeoff > float(self.behaviour.split(":", 1)[1])
        if self.behaviour.startswith("dropout_moved:") and self.t_takeoff is not None:
            if self.xy_takeoff is None:
                self.xy_takeoff = self.position_enu[:2].copy()
            moved = float(np.linalg.norm(self.position_enu[:2] - self.xy_takeoff))
            self.dropped = self.dropped or moved > float(self.behaviour.split(":", 1)[1])
            return self.dropped
        return False

    # -------------------------------------------------------------- loop
    def _run(self) -> None:
        parser = mav.MAVLink(None, srcSystem=0, srcComponent=0)
        parser.robust_parsing = True
        h = 1.0 / SIM_HZ
        nxt = time.monotonic()
        last_pos = last_hb = last_ext = 0.0
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(4096)
                self.out.peer = addr
                if not self._silent():
                    for msg in parser.parse_buffer(data) or []:
                        self._on_message(msg)
            except (TimeoutError, BlockingIOError):
                pass
            except OSError:
                break
            except Exception:
                pass  # a malformed frame: ignore
            now = time.monotonic()
            while nxt <= now:
                self._step(h)
                nxt += h
            if self._silent():
                continue
            if self.behaviour == "garbage":
                if now - last_pos >= 1.0 / POS_HZ:
                    last_pos = now
                    junk = bytes(self.rng.getrandbits(8) for _ in range(self.rng.randint(1, 60)))
                    self.out.write(b"\xfd" + junk)  # a MAVLink 2 start byte then nonsense
                continue
            if now - last_hb >= 1.0:
                last_hb = now
                base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                    mav.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
                )
                self.mav.heartbeat_send(
                    mav.MAV_TYPE_QUADROTOR,
                    mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                    base,
                    self.mode,
                    mav.MAV_STATE_ACTIVE if self.armed else mav.MAV_STATE_STANDBY,
                )
            if now - last_pos >= 1.0 / POS_HZ:
                last_pos = now
                t_ms = int(1000 * (now - self._boot))
                self.mav.local_position_ned_send(t_ms, *self.p.tolist(), *self.v.tolist())
            if now - last_ext >= 0.2:
                last_ext = now
                state = mav.MAV_LANDED_STATE_IN_AIR if self.airborne else mav.MAV_LANDED_STATE_ON_GROUND
                if self.airborne and self.landing:
                    state = mav.MAV_LANDED_STATE_LANDING
                self.mav.extended_sys_state_send(mav.MAV_VTOL_STATE_MC, state)
            time.sleep(0.001)

    def _ack(self, command: int, result: int) -> None:
        self.mav.command_ack_send(command, result)

    def _on_message(self, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "COMMAND_LONG" and msg.target_system == self.system_id:
            c = int(msg.command)
            self.commands.append(c)
            if c == mav.MAV_CMD_DO_SET_MODE:
                self.mode = int(msg.param2)
                self._ack(c, mav.MAV_RESULT_ACCEPTED)
            elif c == mav.MAV_CMD_COMPONENT_ARM_DISARM:
                if self.behaviour == "refuse_arm":
                    self._ack(c, mav.MAV_RESULT_DENIED)
                    return
                self.armed = msg.param1 > 0.5
                self._ack(c, mav.MAV_RESULT_ACCEPTED)
            elif c == mav.MAV_CMD_NAV_TAKEOFF:
                if not self.armed:
                    self._ack(c, mav.MAV_RESULT_TEMPORARILY_REJECTED)
                    return
                self.takeoff_z = -float(msg.param7)
                self.airborne = True
                self.landing = False
                self.t_takeoff = time.monotonic()
                self.p_sp = self.p.copy()
                self._ack(c, mav.MAV_RESULT_ACCEPTED)
            elif c == mav.MAV_CMD_NAV_LAND:
                self.landing = True
                self.takeoff_z = None
                self.p_sp = self.p.copy()
                self.v_sp[:] = 0.0
                self.a_sp[:] = 0.0
                self._ack(c, mav.MAV_RESULT_ACCEPTED)
            else:
                self._ack(c, mav.MAV_RESULT_UNSUPPORTED)
        elif mtype == "SET_POSITION_TARGET_LOCAL_NED" and msg.target_system == self.system_id:
            if (
                not (self.armed and self.airborne)
                or self.landing
                or msg.coordinate_frame != mav.MAV_FRAME_LOCAL_NED
            ):
                return
            m = int(msg.type_mask)
            p = np.array([msg.x, msg.y, msg.z])
            if not np.all(np.isfinite(p)):
                return
            self.takeoff_z = None
            self.setpoints += 1
            self.p_sp = p if not (m & mav.POSITION_TARGET_TYPEMASK_X_IGNORE) else self.p.copy()
            self.v_sp = (
                np.zeros(3)
                if m & mav.POSITION_TARGET_TYPEMASK_VX_IGNORE
                else np.array([msg.vx, msg.vy, msg.vz])
            )
            self.a_sp = (
                np.zeros(3)
                if m & mav.POSITION_TARGET_TYPEMASK_AX_IGNORE
                else np.array([msg.afx, msg.afy, msg.afz])
            )

    def _step(self, h: float) -> None:
        if not self.airborne:
            self.v[:] = 0.0
            return
        if self.p_sp is None:
            self.p_sp = self.p.copy()
        if self.takeoff_z is not None:  # climb towards the take-off height at CLIMB_MPS
            dz = self.takeoff_z - self.p_sp[2]
            self.p_sp[2] += math.copysign(min(abs(dz), CLIMB_MPS * h), dz)
            self.v_sp = np.array([0.0, 0.0, math.copysign(CLIMB_MPS, dz) if abs(dz) > 1e-3 else 0.0])
            self.a_sp = np.zeros(3)
        if self.landing:
            self.p_sp[2] = min(self.p_sp[2] + LAND_MPS * h, 0.0)
            self.v_sp = np.array([0.0, 0.0, LAND_MPS if self.p_sp[2] < 0.0 else 0.0])
        follow_setpoint(self.p, self.v, self.p_sp, self.v_sp, self.a_sp, h)
        if stop_at_floor(self.p, self.v, up=-1.0):  # NED z down: z > 0 is below the origin
            if self.landing:
                self.airborne = False
                self.landing = False
                self.armed = False
                self.v[:] = 0.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--port", type=int, action="append", required=True)
    ap.add_argument("--behaviour", default="normal")
    args = ap.parse_args()
    fakes = [FakeMavlinkVehicle(p, behaviour=args.behaviour).start() for p in args.port]
    print(f"fake MAVLink vehicles on {args.port} (pid {os.getpid()})", flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        for f in fakes:
            f.stop()


if __name__ == "__main__":
    main()
