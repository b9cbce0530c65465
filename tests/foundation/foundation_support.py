"""Helpers of the foundation tests: the list of gear_rattle_msgs types, sample messages with
every field set to a non-default value, a rosbags typestore built from the .msg/.srv/.action
files, and conversion of rclpy / rosbags / mcap_ros2 messages to plain Python values.

Everything is driven by the interface files themselves, so a field or type added later is
covered without touching the tests.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import re
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
MSGS_DIR = REPO_ROOT / "gear_rattle_msgs"
PACKAGE = "gear_rattle_msgs"

# The message carried on an action's feedback topic (what a recorder sees): goal id + feedback.
_FEEDBACK_MESSAGE_DEF = "unique_identifier_msgs/UUID goal_id\n{pkg}/action/{name}_Feedback feedback\n"


def split_interface(path: Path) -> list[str]:
    """The parts of a .msg (1), .srv (2) or .action (3) file, split at the '---' lines."""
    return re.split(r"^---\s*$", path.read_text(), flags=re.MULTILINE)


def interface_definitions() -> dict[str, str]:
    """ROS type name ("gear_rattle_msgs/msg/EncoderSample") -> message definition text, for every
    message type the package generates that can travel on a topic."""
    defs: dict[str, str] = {}
    for path in sorted((MSGS_DIR / "msg").glob("*.msg")):
        defs[f"{PACKAGE}/msg/{path.stem}"] = path.read_text()
    for path in sorted((MSGS_DIR / "srv").glob("*.srv")):
        request, response = split_interface(path)
        defs[f"{PACKAGE}/srv/{path.stem}_Request"] = request
        defs[f"{PACKAGE}/srv/{path.stem}_Response"] = response
    for path in sorted((MSGS_DIR / "action").glob("*.action")):
        goal, result, feedback = split_interface(path)
        defs[f"{PACKAGE}/action/{path.stem}_Goal"] = goal
        defs[f"{PACKAGE}/action/{path.stem}_Result"] = result
        defs[f"{PACKAGE}/action/{path.stem}_Feedback"] = feedback
        defs[f"{PACKAGE}/action/{path.stem}_FeedbackMessage"] = _FEEDBACK_MESSAGE_DEF.format(
            pkg=PACKAGE, name=path.stem
        )
    return defs


def type_names() -> list[str]:
    return list(interface_definitions())


def bag_type_names() -> list[str]:
    """The types written to bags by rosbags here: all but
    - service requests / responses, which travel on no topic (and which rosbags 0.11.9 cannot
      name: its type system knows only pkg/msg/... and pkg/action/...);
    - the action's FeedbackMessage: rosbags 0.11.9 cannot generate the ros2msg definition of a
      type whose field is an action type (``denormalize_msgtype`` asserts '/msg/'); recording the
      feedback topic needs a hand-made msgdef passed to ``Writer.add_connection``."""
    return [name for name in interface_definitions() if "/srv/" not in name and not name.endswith("_FeedbackMessage")]


def rclpy_type(type_name: str):
    """The generated Python class of a ROS type name."""
    pkg, kind, name = type_name.split("/")
    module = importlib.import_module(f"{pkg}.{kind}")
    if kind == "msg":
        return getattr(module, name)
    base, _, part = name.partition("_")  # SetForcing_Request -> SetForcing, Request
    interface = getattr(module, base)
    if part == "FeedbackMessage":
        return interface.Impl.FeedbackMessage
    return getattr(interface, part)


def rosbags_typestore():
    """rosbags typestore (ROS 2 Kilted) with the gear_rattle_msgs types of bag_type_names()
    registered from the interface files of the source tree."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    typestore = get_typestore(Stores.ROS2_KILTED)
    types = {}
    for name, text in interface_definitions().items():
        if "/srv/" in name:
            continue
        parsed = get_types_from_msg(text, name)
        # rosbags files names like pkg/srv/X_Request under pkg/srv/msg/X_Request: keep ours
        assert len(parsed) == 1, parsed
        types[name] = next(iter(parsed.values()))
    typestore.register(types)
    return typestore


# ------------------------------------------------------------------ sample values
_INT_RANGES = {
    "int8": (-(2**7), 2**7 - 1),
    "int16": (-(2**15), 2**15 - 1),
    "int32": (-(2**31), 2**31 - 1),
    "int64": (-(2**63), 2**63 - 1),
    "uint8": (0, 2**8 - 1),
    "uint16": (0, 2**16 - 1),
    "uint32": (0, 2**32 - 1),
    "uint64": (0, 2**64 - 1),
    "byte": (0, 255),
    "char": (0, 255),
    "octet": (0, 255),
}


def _scalar_value(typ: str, k: int):
    """A non-default value for a primitive type; k varies it between fields and elements."""
    if typ in ("float", "double", "float32", "float64"):
        # exactly representable in float32 too, never 0, and varied by k
        return (-1.0) ** k * (0.15625 + k) * (4.0 if typ in ("double", "float64") else 1.0)
    if typ == "boolean" or typ == "bool":
        return True
    if typ in _INT_RANGES:
        lo, hi = _INT_RANGES[typ]
        return hi - k if k % 2 == 0 or lo == 0 else lo + k  # extremes: catch truncation / sign errors
    if typ in ("string", "wstring") or typ.startswith("string<") or typ.startswith("wstring<"):
        return f"rattle-{k} ε φ/Ω"
    raise ValueError(f"no sample value for type {typ!r}")


def fill_sample(msg, seed: int = 0):
    """Set every field of an rclpy message (recursively) to a non-default value; returns msg."""
    for k, (field, typ) in enumerate(msg.get_fields_and_field_types().items()):
        kk = seed + k + 1
        current = getattr(msg, field)
        seq = re.fullmatch(r"sequence<(.+?)(?:, \d+)?>", typ)
        arr = re.fullmatch(r"(.+)\[(\d+)\]", typ)
        if seq or arr:
            elem = (seq or arr).group(1)
            n = int(arr.group(2)) if arr else 3
            if "/" in elem:
                elem_cls = type(current[0]) if arr else _nested_class(msg, field)
                value = [fill_sample(elem_cls(), kk + i) for i in range(n)]
            else:
                value = [_scalar_value(elem, kk + i) for i in range(n)]
            setattr(msg, field, value)
        elif "/" in typ:
            fill_sample(current, kk * 10)
        else:
            if typ == "uint32" and field == "nanosec":
                setattr(msg, field, 999_999_999 - kk)  # builtin_interfaces/Time: nanosec < 1e9
            else:
                setattr(msg, field, _scalar_value(typ, kk))
    return msg


def _nested_class(msg, field):
    slot_types = msg.SLOT_TYPES[list(msg.get_fields_and_field_types()).index(field)]
    value_type = slot_types.value_type
    module = importlib.import_module(".".join(value_type.namespaces))
    return getattr(module, value_type.name)


def sample_message(type_name: str, seed: int = 0):
    return fill_sample(rclpy_type(type_name)(), seed)


# ------------------------------------------------------------------ plain values for comparison
_CONSTANT = re.compile(r"[A-Z][A-Z0-9_]*")


def constants(value) -> dict:
    """Constants of an rclpy or rosbags message class or instance (name -> value)."""
    cls = value if isinstance(value, type) else type(value)
    if hasattr(cls, "get_fields_and_field_types"):  # rclpy: constants live on the metaclass
        return {k: getattr(cls, k) for k in dir(cls) if _CONSTANT.fullmatch(k) and k != "SLOT_TYPES"}
    return {f.name: getattr(value, f.name) for f in dataclasses.fields(cls) if _CONSTANT.fullmatch(f.name)}


def plain(value):
    """rclpy / rosbags / mcap_ros2 message -> nested dict / list / scalars, for equality checks."""
    if hasattr(value, "get_fields_and_field_types"):  # rclpy
        return {f: plain(getattr(value, f)) for f in value.get_fields_and_field_types()}
    if hasattr(value, "__dataclass_fields__"):  # rosbags
        # rosbags classes also carry __msgtype__ and the constants (UPPER_SNAKE) as fields
        return {
            f.name: plain(getattr(value, f.name))
            for f in dataclasses.fields(value)
            if f.name != "__msgtype__" and not _CONSTANT.fullmatch(f.name)
        }
    if hasattr(value, "tolist") and not isinstance(value, (str, bytes)):  # numpy array / array.array
        return [plain(v) for v in value.tolist()]
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, (bytes, bytearray)):
        return list(value)
    if isinstance(value, (str, bool, int, float)) or value is None:
        return value
    slots = getattr(type(value), "__slots__", None)  # mcap_ros2 dynamic classes
    if slots:
        return {s: plain(getattr(value, s)) for s in slots}
    raise TypeError(f"cannot convert {type(value)!r}")


def diff(expected, actual, path: str = "") -> list[str]:
    """Human-readable differences between two plain values (exact float comparison)."""
    if isinstance(expected, dict) and isinstance(actual, dict):
        out = []
        for key in expected.keys() | actual.keys():
            if key not in actual:
                out.append(f"{path}.{key}: missing")
            elif key not in expected:
                out.append(f"{path}.{key}: unexpected")
            else:
                out.extend(diff(expected[key], actual[key], f"{path}.{key}"))
        return out
    if isinstance(expected, list) and isinstance(actual, list):
        if len(expected) != len(actual):
            return [f"{path}: length {len(expected)} != {len(actual)}"]
        return [d for i, (e, a) in enumerate(zip(expected, actual)) for d in diff(e, a, f"{path}[{i}]")]
    if isinstance(expected, float) and isinstance(actual, float) and math.isnan(expected) and math.isnan(actual):
        return []
    if type(expected) is not type(actual) and not (isinstance(expected, int | float) and isinstance(actual, int | float)):
        return [f"{path}: type {type(expected).__name__} != {type(actual).__name__} ({expected!r} vs {actual!r})"]
    return [] if expected == actual else [f"{path}: {expected!r} != {actual!r}"]
