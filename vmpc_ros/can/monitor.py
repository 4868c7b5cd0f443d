"""Receive-side bookkeeping of the bridge: which frames are feedback, which are foreign, which
are broken. Pure (no rclpy, no I/O).

Every received frame is exactly one of:
- an error frame (the CAN controller's CAN_ERR_FLAG frames; SocketCAN delivers them because
  python-can enables the error filter): counted in `error_frames`;
- unknown: an id other than the feedback frame's, or an extended-id frame: `unknown` (on
  socketcan the bridge's kernel filter keeps these away and vmpc_ros/can/foreign.py counts
  them; they arrive here on other interfaces, e.g. python-can's virtual bus);
- malformed: the feedback id with a wrong length, a bad checksum or a value outside the DBC
  range: `malformed` (the reason of the last one kept);
- a repeated AliveCounter (the MCU sent stale data): `counter_errors`, discarded;
- feedback: taken. A skipped counter value (frames lost on the way) is taken and counted in
  `counter_errors` too.
"""

from __future__ import annotations

from dataclasses import dataclass

from vmpc_ros.can.codec import FrameError, McuCodec, McuFeedback


@dataclass(frozen=True)
class ReceiveCounters:
    frames: int
    feedback: int
    unknown: int
    malformed: int
    counter_errors: int
    error_frames: int
    last_problem: str


class ReceiveMonitor:
    def __init__(self, codec: McuCodec):
        self.codec = codec
        self._feedback_id = codec.feedback.frame_id
        self._modulo = codec.feedback.counter_modulo
        self._last_counter: int | None = None
        self.frames = self.feedback = self.unknown = self.malformed = 0
        self.counter_errors = self.error_frames = 0
        self.last_problem = ""

    def on_frame(self, arbitration_id: int, data: bytes, is_extended_id: bool = False,
                 is_error_frame: bool = False) -> McuFeedback | None:
        """Classify one received frame; the decoded feedback, or None."""
        self.frames += 1
        if is_error_frame:
            self.error_frames += 1
            self.last_problem = f"error frame 0x{arbitration_id:X}"
            return None
        if is_extended_id or arbitration_id != self._feedback_id:
            self.unknown += 1
            return None
        try:
            feedback = self.codec.decode_feedback(data)
        except FrameError as exc:
            self.malformed += 1
            self.last_problem = str(exc)
            return None
        last, self._last_counter = self._last_counter, feedback.counter
        if last is not None and feedback.counter != (last + 1) % self._modulo:
            self.counter_errors += 1
            if feedback.counter == last:
                self.last_problem = f"feedback AliveCounter repeated ({last})"
                return None
            self.last_problem = f"feedback AliveCounter jumped {last} -> {feedback.counter}"
        self.feedback += 1
        return feedback

    def counters(self) -> ReceiveCounters:
        return ReceiveCounters(self.frames, self.feedback, self.unknown, self.malformed,
                               self.counter_errors, self.error_frames, self.last_problem)
