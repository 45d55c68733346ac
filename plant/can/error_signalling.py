"""ISO 11898-1 error signalling, bit by bit: which node sends which error flag when, how long
the superposed flags and the error frame last, and how every node's error counters move.

It runs on the error path only (a corrupted frame, a frame nobody acknowledges), from the bit
where the error happens to the end of the error delimiter; an error-free frame never gets here.
The rules, as Bosch's CAN 2.0 (part A/B, sections 7 "error handling" and 8 "fault
confinement", which ISO 11898-1 took over):

- detection: a transmitter monitors every bit it sends (bit error) and expects a dominant ACK
  slot (ACK error); a receiver sees a stuff error at the sixth equal bit of the dynamically
  stuffed region, or a fixed stuff bit (CAN FD CRC field) equal to the bit before it; a form
  error where a fixed-form bit (CRC delimiter, ACK delimiter, EOF but its last bit) is dominant;
  a CRC error, at the ACK delimiter, when what it received is not what was sent.
- error flag, from the bit after the detection: an error-active node sends 6 dominant bits (an
  active flag), an error-passive node recessive bits until it has seen 6 equal consecutive bits
  (a passive flag). The others see an active flag as a stuff or form error and send their own,
  so the flags superpose to 6..12 dominant bits.
- error delimiter: after its flag a node sends recessive bits until it sees one recessive bit,
  then 7 more; the error frame ends 8 recessive bits after the last dominant one.
- counters: a receiver that detects an error adds 1 to REC (fault confinement rule 1), and 8
  when the first bit after its own error flag is dominant (rule 2); a transmitter that sends an
  error flag adds 8 to TEC (rule 3), except an error-passive transmitter with an ACK error that
  sees no dominant bit during its passive flag (rule 3, exception 1).

Not modelled: rule 6 (7+ dominant bits after a flag; no flag here is that long); a disturbance
in the arbitration field that a transmitter would take as lost arbitration (it takes every
mismatch as a bit error); a receiver misreading a stuff bit after a flipped bit keeps the
sender's field boundaries.
"""
# canbench: compiled with mypyc (see CONTRIBUTING.md, "The compiled core")

from __future__ import annotations

from functools import lru_cache
from typing import Final

from canbench.plant.can.bitstream import stuffed_region
from canbench.plant.can.message import Frame

FLAG_BITS: Final = 6
DELIMITER_BITS: Final = 8
STUFF_RUN: Final = 6  # the sixth equal bit in a stuffed region is a stuff error
REC_ERROR: Final = 1
REC_DOMINANT_AFTER_FLAG: Final = 8
TEC_ERROR: Final = 8
#: bits after the stuffed region: CRC delimiter, ACK slot, ACK delimiter, EOF(7)
_TAIL_BITS: Final = 10

_IN_FRAME: Final = 0
_ACTIVE_FLAG: Final = 1
_PASSIVE_FLAG: Final = 2
_DELIMITER_WAIT: Final = 3
_DELIMITER: Final = 4
_DONE: Final = 5

#: what the transmitter detected first (SocketCAN's error classes tell them apart in a log)
DETECTED_BIT: Final = 1
DETECTED_ACK: Final = 2
DETECTED_FORM: Final = 3
DETECTED_BY_RECEIVER: Final = 4


class Participant:
    """One node taking part in the signalling; index 0 of a list is the transmitter."""

    def __init__(self, passive: bool, disturbed: bool) -> None:
        self.passive = passive
        self.disturbed = disturbed  # sees the disturbed bit inverted
        self.phase = _IN_FRAME
        self.count = 0
        self.last = 1
        self.run = 0
        self.flag_start = -1
        self.after_flag = False
        self.dominant_in_flag = False
        self.ack_error = False
        self.crc_bad = False
        self.tec_delta = 0
        self.rec_delta = 0


class ErrorSignal:
    """The outcome: positions are bit indices from SOF (0)."""

    def __init__(
        self,
        flag_start: int,
        end: int,
        dominant_bits: int,
        detected: int,
        participants: list[Participant],
    ) -> None:
        self.flag_start = flag_start  # the first error flag's first bit
        self.end = end  # one past the last bit of the error delimiter
        self.dominant_bits = dominant_bits  # dominant bits from the first flag on: the flags
        self.detected = detected
        self.participants = participants
        #: the first bit of the recessive run the error frame ends with (bus-off nodes count
        #: 11-bit sequences of recessive bits to recover); set by `signal`
        self.recessive_from = end

    @property
    def error_frame_bits(self) -> int:
        """Error flags and delimiter, the first flag's first bit to the delimiter's last."""
        return self.end - self.flag_start


class FrameLayout:
    """A frame's bits as the transmitter sends them, SOF to the end of the CRC sequence."""

    def __init__(self, stream: str, dynamic_end: int, fixed_positions: frozenset[int]) -> None:
        self.stream = stream
        self.dynamic_end = dynamic_end  # dynamic stuffing ends here (the whole stream if classic)
        self.fixed_positions = fixed_positions  # CAN FD CRC field's fixed stuff bits


def _driven(node: Participant, is_transmitter: bool, stream: str, t: int) -> int:
    phase = node.phase
    if phase == _ACTIVE_FLAG:
        return 0
    if phase != _IN_FRAME:
        return 1
    length = len(stream)
    if is_transmitter:
        return int(stream[t]) if t < length else 1
    if t == length + 1:  # ACK slot: a receiver acknowledges what it received intact
        return 1 if node.crc_bad else 0
    return 1


def _receiver_detects(node: Participant, bit: int, t: int, layout: FrameLayout) -> bool:
    """The receive checks of one bit (stuff, fixed stuff, form, CRC); True on an error."""
    length = len(layout.stream)
    previous = node.last
    node.run = node.run + 1 if bit == previous else 1
    node.last = bit
    if t < layout.dynamic_end:
        return node.run >= STUFF_RUN
    if t < length:
        return t in layout.fixed_positions and bit == previous
    if t == length or length + 3 <= t < length + _TAIL_BITS - 1:
        return bit == 0  # CRC delimiter, EOF (its last bit is a don't-care for receivers)
    if t == length + 2:  # ACK delimiter, then the CRC check
        return bit == 0 or node.crc_bad
    return False


def _transmitter_detects(node: Participant, bit: int, driven: int, t: int, length: int) -> int:
    if t == length + 1:
        return DETECTED_ACK if bit == 1 else 0
    if bit != driven:
        return DETECTED_FORM if t > length + 1 else DETECTED_BIT
    return 0


def _start_flag(node: Participant, t: int, is_transmitter: bool, ack_error: bool) -> None:
    node.flag_start = t + 1
    node.count = 0
    node.phase = _PASSIVE_FLAG if node.passive else _ACTIVE_FLAG
    if is_transmitter:
        node.ack_error = ack_error
        if not (node.passive and ack_error):
            node.tec_delta += TEC_ERROR
    else:
        node.rec_delta += REC_ERROR


def _after_flag_bit(node: Participant, bit: int, is_transmitter: bool, t: int) -> bool:
    """Flag and delimiter bookkeeping for one seen bit; True when the delimiter is complete."""
    phase = node.phase
    if phase == _ACTIVE_FLAG:
        node.count += 1
        if node.count == FLAG_BITS:
            node.phase, node.after_flag = _DELIMITER_WAIT, True
    elif phase == _PASSIVE_FLAG:
        node.count = node.count + 1 if node.count and bit == node.last else 1
        node.last = bit
        node.dominant_in_flag = node.dominant_in_flag or bit == 0
        if node.count == FLAG_BITS:
            node.phase, node.after_flag = _DELIMITER_WAIT, True
            if is_transmitter and node.ack_error and node.dominant_in_flag:
                node.tec_delta += TEC_ERROR
    elif phase == _DELIMITER_WAIT:
        if node.after_flag and bit == 0 and not is_transmitter:
            node.rec_delta += REC_DOMINANT_AFTER_FLAG
        node.after_flag = False
        if bit == 1:
            node.phase, node.count = _DELIMITER, 1
    elif phase == _DELIMITER:
        node.count = node.count + 1 if bit == 1 else 0
        if node.count == DELIMITER_BITS:
            node.phase = _DONE
            return True
    return False


def _prime(node: Participant, stream: str, start: int) -> None:
    """The run of equal bits a receiver has seen just before `start` (idle is recessive)."""
    last = int(stream[start - 1]) if start > 0 else 1
    run = 0
    i = start - 1
    while i >= 0 and int(stream[i]) == last and run < STUFF_RUN:
        run += 1
        i -= 1
    node.last, node.run = last, run


def signal(
    layout: FrameLayout,
    participants: list[Participant],
    start: int,
    disturbed_bit: int = -1,
) -> ErrorSignal | None:
    """Run the bits from `start` until every node has ended its error delimiter.

    `disturbed_bit`: the bit every `disturbed` participant sees inverted (-1: none); a
    receiver that saw it has a CRC error unless a stuff or form error came first. None if
    nobody detects an error.
    """
    stream = layout.stream
    length = len(stream)
    for node in participants[1:]:
        _prime(node, stream, start)
    detected = 0
    done = 0
    first_flag = -1
    dominant = 0
    last_dominant = start - 1 - (len(stream[:start]) - len(stream[:start].rstrip("1")))
    t = start
    while done < len(participants) and t < length + 4 * _TAIL_BITS:
        wire = 1
        for index, node in enumerate(participants):
            wire &= _driven(node, index == 0, stream, t)
        if wire == 0:
            last_dominant = t
            if first_flag >= 0:
                dominant += 1
        for index, node in enumerate(participants):
            bit = wire ^ 1 if node.disturbed and t == disturbed_bit else wire
            if node.disturbed and t == disturbed_bit:
                node.crc_bad = True
            is_transmitter = index == 0
            if node.phase == _IN_FRAME:
                if is_transmitter:
                    found = _transmitter_detects(
                        node, bit, _driven(node, True, stream, t), t, length
                    )
                    if found:
                        detected = detected or found
                        _start_flag(node, t, True, found == DETECTED_ACK)
                    elif t >= length + _TAIL_BITS - 1:
                        node.phase = _DONE  # the frame was valid for the transmitter
                        done += 1
                elif _receiver_detects(node, bit, t, layout):
                    _start_flag(node, t, False, False)
                elif t >= length + _TAIL_BITS - 1:
                    node.phase = _DONE  # it accepted the frame
                    done += 1
                if node.flag_start >= 0 and (first_flag < 0 or node.flag_start < first_flag):
                    first_flag = node.flag_start
            elif node.phase != _DONE and _after_flag_bit(node, bit, is_transmitter, t):
                done += 1
        t += 1
    if first_flag < 0:
        return None
    if not detected:
        detected = DETECTED_BY_RECEIVER
    outcome = ErrorSignal(first_flag, t, dominant, detected, participants)
    outcome.recessive_from = last_dominant + 1
    return outcome


@lru_cache(maxsize=1024)
def _layout(
    arbitration_id: int,
    data: bytes,
    is_extended: bool,
    is_remote: bool,
    dlc: int,
    is_fd: bool,
    bitrate_switch: bool,
    error_state_indicator: bool,
) -> FrameLayout:
    stream, dynamic_end, fixed = stuffed_region(
        arbitration_id,
        data,
        is_extended=is_extended,
        is_remote=is_remote,
        dlc=dlc if is_remote or dlc != len(data) else None,
        is_fd=is_fd,
        bitrate_switch=bitrate_switch,
        error_state_indicator=error_state_indicator,
    )
    return FrameLayout(stream, dynamic_end, frozenset(fixed))


def layout_of(frame: Frame) -> FrameLayout:
    """The frame's bits as sent (cached: a lone sender resends one frame over and over)."""
    return _layout(
        frame.arbitration_id,
        frame.data,
        frame.is_extended_id,
        frame.is_remote_frame,
        frame.dlc,
        frame.is_fd,
        frame.bitrate_switch,
        frame.error_state_indicator,
    )


def ack_error(layout: FrameLayout, passive: bool) -> ErrorSignal:
    """A transmitter alone with no node to acknowledge: it sees a recessive ACK slot."""
    outcome = signal(layout, [Participant(passive, False)], len(layout.stream))
    assert outcome is not None  # a recessive ACK slot is always an ACK error
    return outcome
