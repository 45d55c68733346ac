"""The fault grammar, written once as data: every kind, its target, its keys and its modes.

    SPEC   := KIND ":" TARGET { ":" FIELD }
    FIELD  := KEY "=" VALUE | MODE

"@T" at the end of any field is shorthand for at=T. The parser (`parser.py`), the `--help`
text and the fault kinds section of docs/FAULTS.md (`reference.py`) and the validation errors
all read this table; a key's `option` is the keyword the hardware's `inject_fault` receives
(keys without one are the injector's own: windows, schedules, wire rules).
"""

from __future__ import annotations

from dataclasses import dataclass

from canbench.tools.faults import values as v
from canbench.tools.faults.values import Value

#: What a kind is aimed at: the `fault_targets()` group its TARGET is looked up in.
WIRE, NODE, SENSOR, OBJECT = "wires", "nodes", "sensors", "objects"


@dataclass(frozen=True)
class Key:
    """One option: `name=VALUE`, what it does, its default (text) and the hardware keyword."""

    name: str
    value: Value
    meaning: str
    default: str = ""
    option: str = ""


@dataclass(frozen=True)
class Kind:
    """One fault kind. `required` keys must be given; `ends_after_for`: for=S removes it."""

    name: str
    target: str
    summary: str
    keys: tuple[Key, ...] = ()
    required: tuple[str, ...] = ()
    ends_after_for: bool = False

    def key(self, name: str) -> Key | None:
        return next((key for key in self.keys if key.name == name), None)


@dataclass(frozen=True)
class Mode:
    """A sensor fault mode and the keys that go with it."""

    name: str
    summary: str
    keys: tuple[str, ...] = ()


AT = Key("at", v.TIME, "when it acts (@T is short for at=T)", "at once")
_FROM = Key("from", v.TIME, "the window opens", "at once")
_TO = Key("to", v.TIME, "the window closes", "never")
_FOR = Key("for", v.DURATION, "the window's length (instead of to=)")
_IDS = Key("id", v.IDS, "frames with these ids", "every id")
_SENDER = Key("sender", v.NAME, "frames from this node", "any node")
_P = Key("p", v.SHARE, "chance that a chosen frame is struck", "1")
_COUNT = Key("count", v.COUNT, "at most N frames", "no limit")
_RECEIVERS = Key("receivers", v.NAMES, "only these nodes are struck", "every node")
_EXT = Key("ext", v.YES_NO, "29-bit identifiers", "no")
_CHANNEL = Key("channel", v.NAME, "the MCU's CAN channel", "its first", option="channel")
_FRAME_KEYS = (_IDS, _SENDER, _FROM, _TO, _FOR, _P, _COUNT)
_SENSOR_KEYS = (
    Key("for", v.DURATION, "cleared after S", "never"),
    Key("sigma", v.NOISE_V, "extra noise (noisy)", "the sensor's own", option="sigma_v"),
    Key(
        "fraction",
        v.SHARE,
        "share of edges lost (missing-edges)",
        "the sensor's own",
        option="fraction",
    ),  # fmt: skip
    Key("value", v.VOLTS, "the held output (stuck)", "the present reading", option="value_v"),
    Key("rail", v.RAIL, "which rail (saturated)", "high", option="rail"),
)

KINDS: dict[str, Kind] = {
    kind.name: kind
    for kind in (
        Kind("drop", WIRE, "receivers lose the chosen frames (a receiver overrun)",
             (*_FRAME_KEYS, _RECEIVERS)),
        Kind("corrupt", WIRE, "a bit error in the chosen frames; receivers=: a disturbance only"
             " they see", (*_FRAME_KEYS, _RECEIVERS)),
        Kind("delay", WIRE, "the chosen frames wait S in their sender before they arbitrate",
             (Key("by", v.POSITIVE_DURATION, "how long each frame waits"), *_FRAME_KEYS),
             ("by",)),
        Kind("babble", WIRE, "a babbling node floods one id", (
            Key("id", v.ID, "the id it floods"), _EXT, _FROM, _TO, _FOR,
            Key("dlc", v.DLC, "data bytes a frame", "8"),
            Key("period", v.DURATION, "gap between its frames", "back to back"),
        ), ("id",)),
        Kind("spoof", WIRE, "a second producer: one frame on id= after each frame on after=", (
            Key("id", v.ID, "the id it sends"),
            Key("after", v.ID, "the id it answers"),
            Key("data", v.HEX, "the data it sends"),
            _EXT, _FROM, _TO, _FOR, _COUNT,
        ), ("id", "after", "data")),
        Kind("bus-off", NODE, "TEC past 255; the controller recovers after 128 x 11 bits",
             (AT, _CHANNEL)),
        Kind("disconnect", NODE, "cable cut: silent both ways", (
            AT, Key("for", v.POSITIVE_DURATION, "reconnected after S", "never"), _CHANNEL,
        ), ends_after_for=True),
        Kind("reset", NODE, "MCU reset: RAM lost, outputs to 0, boots again", (AT,)),
        Kind("brown-out", NODE, "supply dip: dead for S, then a power-on boot", (
            AT, Key("for", v.POSITIVE_DURATION, "how long the supply is off", option="off_s"),
        ), ("for",)),
        Kind("hold-reset", NODE, "reset held (without @T the node never starts)", (
            Key("at", v.TIME, "when it acts (@T is short for at=T)", "from power-on"),
            Key("for", v.DURATION, "released after S", "never"),
        ), ends_after_for=True),
        Kind("overrun", NODE, "every activation of the node's tasks costs S more", (
            AT, Key("by", v.DURATION, "the extra cost", option="by_s"),
            Key("task", v.NAME, "only this task", "every task", option="task"),
            Key("for", v.DURATION, "back to normal after S", "never"),
        ), ("by",), ends_after_for=True),
        Kind("drift", NODE, "the oscillator runs fast by ppm= (negative: slow), from power-on",
             (Key("ppm", v.PPM, "the oscillator's error", option="ppm"),), ("ppm",)),
        Kind("sensor", SENSOR, "a sensor or the lead to its pin fails in MODE",
             (AT, *_SENSOR_KEYS), ends_after_for=True),
        Kind("displace", OBJECT, "a plant's object moved by (dx, dy) mm and let go", (
            AT, Key("dx", v.MM, "x move", "0"), Key("dy", v.MM, "y move", "0"),
        )),
    )
}  # fmt: skip

SENSOR_MODES: dict[str, Mode] = {
    mode.name: mode
    for mode in (
        Mode("open", "a cut lead: the pin floats to its pull-down"),
        Mode("noisy", "extra noise on the signal (a worn track)", ("sigma",)),
        Mode("disconnect", "an encoder's lines cut: edges stop"),
        Mode("missing-edges", "a share of encoder edges is lost for good", ("fraction",)),
        Mode("stuck", "the output holds one value", ("value",)),
        Mode("saturated", "the output sits at a rail", ("rail",)),
        Mode("clear", "the sensor's fault ends"),
    )
}

EXAMPLES = (
    "corrupt:can0:p=0.01",
    "drop:can0:id=0x181:from=1:to=2",
    "delay:can0:id=0x080:by=2ms",
    "babble:can0:id=0x000:from=2",
    "reset:drive_squeeze@3",
    "brown-out:drive_right@1.0:for=0.2",
    "sensor:pot:open@2",
)


def keys_of(kind: Kind) -> dict[str, Key]:
    """Every key the kind accepts: its own and at= (always accepted, through @T or at=T)."""
    return {"at": AT, **{key.name: key for key in kind.keys}}
