"""Kernel-timed setpoints on SocketCAN: the Linux broadcast manager (CAN_BCM) sends a table planned ahead.

With the ``bcm`` sender (``replay --sender bcm``) the replay does not put the setpoint frames on the bus
itself. It keeps one TX operation of the kernel's broadcast manager (``net/can/bcm.c``) on the setpoint
id. Its table is a ring of N = 256 frames (``MAX_NFRAMES``) in which the frame for slot ``s`` sits at
position ``(s - a) mod N`` (``a``: the slot at which the kernel's timer last started). Each time the
replay writes it, it holds

    the setpoints of the H slots from the kernel's next one on      (fresh: counters and checksums
                                                                     computed here, from the replay's
                                                                     own forecast)
    at every other position: a copy of the last of them             (the same alive counter: stale)

and the operation runs with ``ival1 = period``, ``ival2 = 0`` and ``count = H + C`` (C stale copies):
the kernel sends at most H + C more frames, one per period, and then stops. The table never holds an
older setpoint than the kernel's next one, and the count ends the stream long before the ring could
wrap around to the start of the fresh ones (it would take a lag of N - H - C frames, two seconds at
100 Hz, between the replay's last look at the bus and its write), so the kernel can never send an old
target with a fresh-looking counter.

- Refresh: every H/2 slots, and at once when the replay's setpoint for a slot differs from the one in
  the table (an abort, a stop request, the start of the run or of a ramp-down: the next slot the kernel
  sends already carries it), a TX_SETUP with SETTIMER and without STARTTIMER or TX_RESET_MULTI_IDX
  rewrites the ring: the kernel keeps its timer phase and its position. Because the frames sit at their
  slots' positions, a refresh that lands a frame later than planned (this process preempted between
  its look at the bus and the call) changes nothing: no frame goes out twice and none is skipped.
- Stall: if this process does not run, the kernel goes on with the planned setpoints for up to H slots,
  then sends the same alive counter C times (stale: the dyno rejects them) and then nothing. When the
  replay runs again it takes the frames the kernel sent as sent, counts the silent slots as skipped and
  starts the timer again (STARTTIMER | TX_RESET_MULTI_IDX: the schedule re-anchors); the cycle runs on
  later, as with the python sender.
- End: TX_DELETE once the last frame has left (closing the socket deletes the operation too, so a
  killed replay stops the stream).

The kernel's timer is relative: ``bcm_tx_timeout_handler`` re-arms it at ``ktime_get() + ival1``, so
the kernel's period is ``ival1`` plus the timer's latency, and its schedule drifts against any absolute
one. The sender follows the kernel's phase: a raw socket on the channel receives the kernel's local
echo of every setpoint frame with its kernel timestamp, and slot ``k`` is expected ``(k - j) * period``
after the echo of slot ``j``. The replay prepares slot ``k`` half a period before that.

Log: a setpoint sent this way is logged when the kernel's echo of it comes back, as what the kernel
sent: ``sent_s`` is the echo's kernel timestamp (when the frame went out), ``scheduled_s`` the kernel
time planned for it (``(k - j) * period`` after the echo of slot ``j``, when the replay committed it).
Stale copies appear as raw frames only (``/can/frames``), not as setpoints.
"""

from __future__ import annotations

import collections
import socket
import time

import can
from can.interfaces.socketcan import constants as bcm_constants
from can.interfaces.socketcan.socketcan import SocketcanBus, build_bcm_header, build_can_frame

from ..runs import schema as rec
from ..errors import BusError, InputError
from .bus import make_message
from .replay import PlannedSetpoint

#: how far ahead the table carries fresh setpoints, s: a stall of the replay shorter than this leaves
#: the stream on time
FRESH_S = 0.5
#: how long the stale copies last after them, s (then the stream stops)
STALE_S = 0.05
#: the most frames one broadcast-manager operation takes (``MAX_NFRAMES`` in net/can/bcm.c)
MAX_NFRAMES = 256
MAX_STALE_FRAMES = 32
#: receive buffer of the echo socket, bytes: a stall of seconds must not overflow it
ECHO_RCVBUF = 1 << 20
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
#: how long to wait for the kernel's echo of a frame sent at once (STARTTIMER) or of the last frame, s
ECHO_TIMEOUT_S = 0.2


def table_sizes(period_s: float) -> tuple[int, int]:
    """(H, H + C): the fresh setpoints the kernel's table carries ahead, and how many frames the kernel
    may send after a write (``count``), at this setpoint period. H + C is at most half the ring, so the
    count ends the stream at least N/2 frames before the ring could wrap around."""
    stale = min(max(1, round(STALE_S / period_s)), MAX_STALE_FRAMES)
    fresh = min(max(2, round(FRESH_S / period_s)), MAX_NFRAMES // 2 - stale)
    return fresh, fresh + stale


def ring_table(anchor_slot: int, first_slot: int, fresh_frames: list, n_frames: int = MAX_NFRAMES) -> list:
    """The kernel's ring: ``fresh_frames`` (data bytes of slots ``first_slot``, ``first_slot + 1``, ...)
    at their slots' positions ``(slot - anchor_slot) mod n_frames``, and a copy of the last of them at
    every other position, so the ring holds no frame older than ``first_slot``'s."""
    if not 0 < len(fresh_frames) <= n_frames:
        raise ValueError(f"a ring of {n_frames} frames takes 1..{n_frames} fresh ones, got {len(fresh_frames)}")
    table = [fresh_frames[-1]] * n_frames
    for i, data in enumerate(fresh_frames):
        table[(first_slot + i - anchor_slot) % n_frames] = data
    return table


def match_echo(data: bytes, expected_slot: int, tables, copy_data, last_fresh_slot, window: int = 4):
    """What the kernel sent when ``data`` came back on the bus: ``("fresh", slot, entry)`` for the planned
    frame of a slot from ``expected_slot`` on (a few ahead, should an echo have been lost), looked up in
    ``tables`` (dicts slot -> (setpoint, data), newest first), ``("copy", None, None)`` for a stale copy
    after the table's last fresh frame, else ``("other", None, None)`` (a frame sent twice)."""
    for slot in range(expected_slot, expected_slot + window):
        for table in tables:
            entry = table.get(slot)
            if entry is not None and entry[1] == data:
                return "fresh", slot, entry
    if data == copy_data and expected_slot > last_fresh_slot:
        return "copy", None, None
    return "other", None, None


class BroadcastManager:
    """One TX operation of the kernel's broadcast manager for the frames of a FrameSpec on ``channel``."""

    def __init__(self, channel: str, frame):
        self.channel, self.frame = channel, frame
        self.can_id = frame.arbitration_id | (bcm_constants.CAN_EFF_FLAG if frame.is_extended_id else 0)
        self.fd_flag = bcm_constants.CAN_FD_FRAME if frame.is_fd else 0
        try:
            self.sock = socket.socket(socket.AF_CAN, socket.SOCK_DGRAM, socket.CAN_BCM)
            self.sock.connect((channel,))
        except (OSError, AttributeError) as err:
            raise BusError(f"cannot open the CAN broadcast manager on {channel}: {err}") from None
        self.active = False
        self._packed = {}

    def message(self, frames: list, count: int, period_s: float, start: bool) -> bytes:
        """The TX_SETUP message: the ring ``frames`` (data bytes), of which the kernel sends ``count``, one
        per ``period_s``, then stops (``ival2`` = 0); ``start``: from position 0, the first now
        (STARTTIMER | TX_RESET_MULTI_IDX), else keep the timer's phase and position."""
        usec = int(round(period_s * 1e6))
        flags = bcm_constants.SETTIMER | self.fd_flag
        if start:
            flags |= bcm_constants.STARTTIMER | bcm_constants.TX_RESET_MULTI_IDX
        head = build_bcm_header(bcm_constants.CAN_BCM_TX_SETUP, flags, count, usec // 1_000_000,
                                usec % 1_000_000, 0, 0, self.can_id, len(frames))
        return head + b"".join(self._frame(data) for data in frames)

    def _frame(self, data: bytes) -> bytes:
        packed = self._packed.get(data)
        if packed is None:
            if len(self._packed) > 4096:
                self._packed.clear()
            packed = self._packed[data] = build_can_frame(make_message(self.frame, data))
        return packed

    def send(self, message: bytes) -> None:
        self.sock.send(message)
        self.active = True

    def delete(self) -> None:
        if self.active:
            self.active = False
            self.sock.send(build_bcm_header(bcm_constants.CAN_BCM_TX_DELETE, 0, 0, 0, 0, 0, 0, self.can_id, 0))

    def close(self) -> None:
        self.sock.close()   # the kernel deletes the socket's operations with it


class BcmSender:
    """Setpoints sent by the kernel's broadcast manager from a table planned ahead (module docstring)."""

    name = "bcm"

    def __init__(self, replay):
        bus = replay.bus
        if not isinstance(bus, SocketcanBus):
            raise InputError(f"replay sender bcm: needs a socketcan bus (the Linux kernel's broadcast manager), "
                             f"got {getattr(bus, 'channel_info', type(bus).__name__)}")
        if replay.profile.has_grade and replay.protocol.setpoint_extra:
            raise InputError("replay sender bcm: sends the main setpoint message only; a graded cycle's grade "
                             "message needs the python sender")
        self.replay = replay
        self.protocol = replay.protocol
        self.period_s = replay.period_s
        self.fresh, self.count = table_sizes(self.period_s)
        self.anchor = 0               # the slot at position 0 of the kernel's ring
        self.refresh_every = max(1, self.fresh // 2)
        self.channel = bus.channel
        self.bcm = BroadcastManager(self.channel, self.protocol.setpoint_frame)
        self.echo = self._open_echo_socket()
        self.wall_minus_perf_s = time.time() - time.perf_counter()
        self.plan = {}                # slot -> (PlannedSetpoint, data) of the table and the frames committed
        self.replaced = {}            # slot -> (setpoint, data) a refresh replaced (an echo may still come)
        self.sent = {}                # slot -> (setpoint, data, kernel time) of the frames that came back
        self.planned_time = {}        # slot -> perf s the kernel was expected to send it
        self.ignore_before = 0.0      # echoes older than the last timer start (perf s) are ignored
        self.table_first = 0          # slot of the current table's first frame
        self.table_last_fresh = -1    # slot of the current table's last fresh frame
        self.copy_data = None
        self.copies_seen = 0
        self.last_slot = None         # the last slot whose frame came back
        self.last_time = None         # perf s of the last echo (fresh or copy), or of the last STARTTIMER
        self.tick_slot = None         # the slot position of that moment on the kernel's timer
        self.next_refresh = 0
        self.last_committed = None
        self.restart_due = True
        self.recent = collections.deque(maxlen=4 * self.count + 64)
        self.closed = False

    def _open_echo_socket(self):
        frame = self.protocol.setpoint_frame
        mask = 0x1FFFFFFF if frame.is_extended_id else 0x7FF
        try:
            echo = can.Bus(interface="socketcan", channel=self.channel, fd=frame.is_fd,
                           can_filters=[{"can_id": frame.arbitration_id, "can_mask": mask,
                                         "extended": frame.is_extended_id}])
        except Exception as err:  # python-can raises CanError, OSError, ... per backend
            self.bcm.close()
            raise BusError(f"cannot open an echo socket on {self.channel}: {err}") from None
        for option in (SO_RCVBUFFORCE, socket.SO_RCVBUF):
            try:
                echo.socket.setsockopt(socket.SOL_SOCKET, option, ECHO_RCVBUF)
                break
            except OSError:
                continue
        return echo

    # ------------------------------------------------------------------ the kernel's phase

    def slot_time(self, k: int) -> float:
        """When the kernel sends slot ``k`` (perf s), from the last echo: one period per slot."""
        return self.last_time + (k - self.tick_slot) * self.period_s

    def _read_echoes(self) -> None:
        while True:
            try:
                msg = self.echo.recv(0.0)
            except Exception as err:  # python-can raises CanOperationError, OSError, ...
                self.replay._bus_failed(f"CAN receive failed on {self.channel} (echo): {err}")
                return
            if msg is None:
                return
            self._on_echo(bytes(msg.data), msg.timestamp - self.wall_minus_perf_s)

    def _on_echo(self, data: bytes, t_kernel: float) -> None:
        expected = self.last_slot + 1 if self.last_slot is not None else min(self.plan, default=0)
        kind, slot, entry = match_echo(data, expected, (self.plan, self.replaced), self.copy_data,
                                       self.table_last_fresh)
        if self.tick_slot is None or t_kernel < self.ignore_before:
            return
        self.last_time = t_kernel
        replay = self.replay
        if kind == "fresh":
            self.last_slot = self.tick_slot = slot
            self.sent[slot] = (entry[0], entry[1], t_kernel)
            setpoint = entry[0]
            # logged as it went out: what the kernel sent, when (a frame planned for a slot the replay had
            # already decided otherwise, shortly before the kernel sent it, is logged as what it was)
            replay._log_setpoint(slot, self.planned_time.get(slot, t_kernel), t_kernel, data, setpoint.speed_mps,
                                 setpoint.accel_mps2, setpoint.mode, planned=setpoint)
        else:
            self.tick_slot += 1
            if kind == "copy":
                self.copies_seen += 1
            # a stale copy (or a frame sent twice) went out: raw frame only, it carries no new setpoint
            replay.recorder.put(rec.FRAMES_TOPIC, replay.clock.ns(t_kernel), rec.frame_message(
                "tx", self.protocol.setpoint_id, data, self.protocol.setpoint_frame.is_extended_id))

    def _wait_mid_period(self, k: int) -> None:
        """Take feedback until half a period before the kernel sends slot ``k``; if the frame of slot
        ``k - 1`` has not come back by then (the kernel is late), give it up to 0.4 periods more."""
        replay, half = self.replay, self.period_s / 2
        extra_until = None
        while True:
            replay._wait(self.slot_time(k) - half)
            self._read_echoes()
            now = time.perf_counter()
            if self.slot_time(k) - half > now + 1e-4:
                continue                        # a later echo moved the kernel's phase
            if self.last_slot is not None and self.last_slot >= k - 1:
                return
            extra_until = extra_until or now + 0.4 * self.period_s
            if now >= extra_until:
                return
            replay._wait(min(extra_until, now + 0.0005))
            self._read_echoes()
            if self.last_slot is not None and self.last_slot >= k - 1:
                return

    def _stale(self, now: float) -> bool:
        """The kernel has no fresh frame left to send next: its table ran out (this process was late)."""
        if self.copies_seen:
            return True
        if self.last_slot is not None and self.last_slot >= self.table_last_fresh:
            return now > self.last_time + 0.9 * self.period_s
        return now > self.slot_time(self.table_last_fresh) + self.period_s

    # ------------------------------------------------------------------ sending

    def send(self, k, speed_mps, accel_mps2, mode):
        """The replay's setpoint for slot ``k``: into the kernel's table; returns the next slot."""
        replay = self.replay
        setpoint = PlannedSetpoint(speed_mps, accel_mps2, replay.cycle_time_s, mode, replay.counter, replay.n_run,
                                   replay.state.phase)
        data = self._encode(setpoint)
        if self.restart_due:
            return self._start(k, setpoint, data)
        old = self.plan.get(k)
        refresh = old is None or old[1] != data or k >= self.next_refresh
        # planned before the wait; if the kernel sends a frame more meanwhile, the ring (frames at their
        # slots' positions) still holds the right ones ahead of it
        table = self._plan_table(self._kernel_next(k), k, setpoint, data) if refresh else None
        self._wait_mid_period(k)
        now = time.perf_counter()
        if self.last_slot is not None and self.last_slot >= k:
            return self._catch_up(k)
        if self._stale(now):
            return self._start(k, setpoint, data)
        if refresh:
            self._install(table, k, start=False)
        else:
            self.plan[k] = (setpoint, data)
        self.planned_time[k] = self.slot_time(k)
        replay.commit(k, setpoint)
        self.last_committed = k
        self._prune(k)
        return k + 1

    def _encode(self, setpoint) -> bytes:
        return self.protocol.encode_setpoint(setpoint.speed_mps, setpoint.accel_mps2, setpoint.cycle_time_s,
                                             setpoint.mode, setpoint.counter)

    def _kernel_next(self, k: int) -> int:
        """The slot the kernel sends next (from its echoes), at most ``k`` and at most a table behind."""
        if self.last_slot is None:
            return k
        return max(k - self.fresh + 1, self.table_first, min(k, self.last_slot + 1))


    def _plan_table(self, first: int, k: int, setpoint, data):
        """(first slot, [(setpoint, data)] fresh frames, table): the frames committed before slot ``k`` that
        the kernel has not sent (from slot ``first``), slot ``k``'s, the forecast, then the stale copies.
        A forecast setpoint already in the plan keeps its encoded frame."""
        frames = [self.plan[slot] for slot in range(first, k)] + [(setpoint, data)]
        for i, planned in enumerate(self.replay.forecast(setpoint, self.fresh - len(frames)), start=k + 1):
            old = self.plan.get(i)
            frames.append(old if old is not None and old[0] == planned else (planned, self._encode(planned)))
        return first, frames

    def _install(self, planned, k: int, start: bool, count: int | None = None) -> bool:
        """TX_SETUP of the ring from :meth:`_plan_table`, of which the kernel sends ``count`` frames (None:
        H + C); the plan takes its frames."""
        first, frames = planned
        if start:
            self.anchor = first
        table = ring_table(self.anchor, first, [frame_data for _, frame_data in frames])
        message = self.bcm.message(table, count or self.count, self.period_s, start)
        try:
            self.bcm.send(message)
        except OSError as err:
            replay = self.replay
            replay.send_errors += 1
            replay.state.send_errors += 1
            replay._bus_failed(f"CAN broadcast manager TX_SETUP failed on {self.channel}: {err}")
            return False
        for slot, entry in enumerate(frames, start=first):
            old = self.plan.get(slot)
            if old is not None and old[1] != entry[1]:
                self.replaced[slot] = old
            self.plan[slot] = entry
        self.table_first = first
        self.table_last_fresh = first + len(frames) - 1
        self.copy_data = frames[-1][1]
        self.copies_seen = 0
        self.next_refresh = k + self.refresh_every
        self.recent.extend(frame_data for _, frame_data in frames)
        return True


    def _start(self, k, setpoint, data):
        """(Re)start the kernel's timer with slot ``k``'s setpoint sent now; after a stall the slots that
        passed without a fresh frame are skipped (the schedule re-anchors)."""
        replay, now = self.replay, time.perf_counter()
        if self.last_time is not None:
            last = self.last_slot if self.last_slot is not None else k - 1
            t_last = self.sent[last][2] if last in self.sent else self.last_time
            k_now = max(k, last + max(1, int(round((now - t_last) / self.period_s))))
            if k_now > k:
                replay.skipped += k_now - k
                replay._event(rec.WARNING, f"bcm: the setpoint table ran out (the replay was held up); "
                                           f"{k_now - k} slots skipped, the kernel's timer restarts")
            k = k_now
        t_call = time.perf_counter()
        sent = self._install(self._plan_table(k, k, setpoint, data), k, start=True)
        t_sent = time.perf_counter()
        if sent:
            self.last_time, self.tick_slot = t_sent, k      # STARTTIMER sent the first frame in the call
            # the kernel's next frame is slot k's; echoes of the frames before the restart no longer count
            self.last_slot, self.ignore_before = k - 1, t_call
            self.copies_seen = 0
            self.restart_due = False
        self.planned_time[k] = t_sent
        replay.commit(k, setpoint)
        self.last_committed = k
        return k + 1

    def _catch_up(self, k):
        """The kernel sent slots ``k`` .. ``last_slot`` from its table while this process did not run:
        they were sent (the replay's own setpoint for slot ``k`` came too late and is dropped)."""
        for slot in range(k, self.last_slot + 1):
            entry = self.sent.get(slot)
            if entry is None:           # its echo was lost: the table's frame of that slot
                if slot not in self.plan:
                    continue
                entry = (*self.plan[slot], self.slot_time(slot))
            self.replay.commit(slot, entry[0])
            self.last_committed = slot
        following = self.last_slot + 1
        if following >= self.next_refresh and following in self.plan and not self._stale(time.perf_counter()):
            # the kernel is still on fresh frames: refresh the table from its next slot right away
            setpoint, data = self.plan[following]
            self._install(self._plan_table(following, following, setpoint, data), following, start=False)
        return following

    def _prune(self, k: int) -> None:
        if k % 64:
            return
        horizon = k - 4 * self.count
        for table in (self.plan, self.replaced, self.sent, self.planned_time):
            for slot in [s for s in table if s < horizon]:
                del table[slot]

    # ------------------------------------------------------------------ the replay's view

    def owns(self, data: bytes) -> bool:
        """A setpoint frame on the bus that this sender's table holds (the kernel sent it)."""
        return data in self.recent

    def finish(self) -> None:
        """End the stream: the ring holds nothing after the last committed frame but its stale copies;
        wait (taking feedback) until that frame has left, then TX_DELETE, then log the echoes still due."""
        if self.closed or self.last_committed is None or not self.bcm.active:
            return
        first = self._kernel_next(self.last_committed)
        if first <= self.last_committed:
            frames = [self.plan[slot] for slot in range(first, self.last_committed + 1)]
            self._install((first, frames), self.last_committed, start=False, count=len(frames) + 1)
        deadline = time.perf_counter() + ECHO_TIMEOUT_S
        self.replay._wait(min(deadline, self.slot_time(self.last_committed) + self.period_s / 2))
        self._read_echoes()
        while (self.last_slot is None or self.last_slot < self.last_committed) and time.perf_counter() < deadline:
            self.replay._wait(time.perf_counter() + 0.001)
            self._read_echoes()
        try:
            self.bcm.delete()
        except OSError as err:
            self.replay._bus_failed(f"CAN broadcast manager TX_DELETE failed on {self.channel}: {err}")
            return
        # a stale copy the kernel sent before the delete (this process was held up past the last frame)
        # is in the log too: its echo is read once the kernel can send nothing more
        self.replay._wait(time.perf_counter() + self.period_s)
        self._read_echoes()

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        try:
            self.bcm.delete()
        except OSError:
            pass
        self.bcm.close()
        self.echo.shutdown()
