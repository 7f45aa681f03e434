"""Message schemas and the msgpack codec.

Every message is a dataclass registered with a type name and a version. On the wire it is a msgpack map of
its fields; the header is a map {stamp, seq, frame}; a numpy array is a map {dtype, shape, data} with `data`
little-endian bytes (and `zlib: true` where the field is compressed). The type name and version travel in the
Zenoh encoding: ``application/msgpack;quadscout.LaserScan/1``.

`decode` validates everything a receiver relies on — msgpack well-formed, the type the key carries, the
version, every field present and no unknown one, scalar types, array dtype and shape, finiteness — and raises
one `DecodeError` naming the key, the type and the field. Units are SI, angles in radians, frames as in
common/geometry.py; each field's docstring line says which. Arrays decode to numpy views on the payload's
bytes (read-only, no copy).

Versioning: a type whose fields change (added, removed, renamed, retyped) takes the next version, and a
decoder reads exactly its own version (another is a DecodeError that names both); a new kind of message is a
new type name at version 1. A batch type (`batch`) carries the samples of a record type (`sample`) as rows:
`sim/truth`, `sensor/imu` and `state/pose` go out once per progress report in lockstep (a real IMU driver
batches its samples the same way), each batch carrying the report.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, ClassVar, get_type_hints

import msgpack
import numpy as np

from quadscout.common import keys

ENCODING_PREFIX = "application/msgpack;quadscout."


class DecodeError(ValueError):
    """A payload that is not a valid message for its key. Names the key, the type and the field."""

    def __init__(self, key: str, type_name: str, field_name: str, reason: str) -> None:
        self.key, self.type_name, self.field_name, self.reason = key, type_name, field_name, reason
        super().__init__(f"{key}: {type_name}.{field_name}: {reason}")


MAX_ARRAY_BYTES = 16 * 2**20  # the largest array a field may declare unless it says otherwise (16 MiB)
MAX_PAYLOAD_BYTES = 80 * 2**20  # the largest payload decode() looks at: above the largest field's limit


@dataclass(frozen=True)
class ArraySpec:
    dtype: str  # little-endian numpy dtype string, e.g. "<f4"
    shape: tuple[int | None, ...]  # None = any length on that axis
    finite: bool = True
    compress: bool = False
    # The largest array (bytes) the field may declare: its shape is checked against this before anything is
    # inflated or allocated, so a small payload cannot make a receiver allocate gigabytes (a zlib bomb).
    max_bytes: int = MAX_ARRAY_BYTES

    # What the decoder's usual case needs, worked out once per field (a dtype string is parsed again on every
    # np.frombuffer).
    @cached_property
    def np_dtype(self) -> np.dtype:
        return np.dtype(self.dtype)

    @cached_property
    def size(self) -> int | None:
        """Element count of a fixed shape; None if an axis is free."""
        return None if None in self.shape else math.prod(self.shape)

    @cached_property
    def check_finite(self) -> bool:
        return self.finite and self.np_dtype.kind == "f"

    def fits(self, shape: list) -> bool:
        """Whether a wire shape (list of sizes) is this field's: equal on the fixed axes, any size on a free one."""
        if self.size is not None:
            return tuple(shape) == self.shape
        return len(shape) == len(self.shape) and all(
            type(n) is int and n >= 0 and (w is None or w == n) for w, n in zip(self.shape, shape, strict=True))


def array(dtype: str, shape: tuple[int | None, ...], *, finite: bool = True, compress: bool = False,
          max_bytes: int = MAX_ARRAY_BYTES) -> Any:
    """A numpy-array field of fixed dtype and shape (None = any size on that axis), at most `max_bytes` bytes."""
    spec = ArraySpec(np.dtype(dtype).newbyteorder("<").str, tuple(shape), finite, compress, int(max_bytes))
    empty = tuple(0 if n is None else n for n in shape)
    return field(default_factory=lambda: np.zeros(empty, dtype=spec.dtype), metadata={"array": spec})


def nonfinite(default: float = math.nan) -> Any:
    """A float field that may be NaN or ±inf (say why where it is used)."""
    return field(default=default, metadata={"nonfinite": True})


@dataclass(slots=True)
class Header:
    stamp: float = 0.0  # sim time, s
    seq: int = 0
    frame: str = "world"


REGISTRY: dict[str, type] = {}


def message(type_name: str, version: int = 1):
    """Class decorator: register a dataclass as a message type."""

    def wrap(cls: type) -> type:
        return _register(dataclass(cls), type_name, version)

    return wrap


def _register(cls: type, type_name: str, version: int) -> type:
    cls.TYPE = type_name
    cls.VERSION = version
    cls.ENCODING = f"{ENCODING_PREFIX}{type_name}/{version}"
    cls._FIELDS = _compile(cls)
    REGISTRY[type_name] = cls
    return cls


def sample(cls: type) -> type:
    """Class decorator: a record that travels as one row of a batch message (`batch`), not as a message."""
    cls = dataclass(cls)
    cls._FIELDS = _compile(cls)
    return cls


# field kinds of the compiled schema
_FLOAT, _FLOAT_ANY, _INT, _BOOL, _STR, _ARRAY, _HEADER, _DICT, _STRLIST = range(9)


def _compile(cls: type) -> tuple[tuple[str, int, Any], ...]:
    hints = get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        t = hints[f.name]
        if "array" in f.metadata:
            out.append((f.name, _ARRAY, f.metadata["array"]))
        elif t is Header:
            out.append((f.name, _HEADER, None))
        elif t is float:
            out.append((f.name, _FLOAT_ANY if f.metadata.get("nonfinite") else _FLOAT, None))
        elif t is bool:
            out.append((f.name, _BOOL, None))
        elif t is int:
            out.append((f.name, _INT, None))
        elif t is str:
            out.append((f.name, _STR, None))
        elif t == dict[str, Any]:
            out.append((f.name, _DICT, None))
        elif t == list[str]:
            out.append((f.name, _STRLIST, None))
        else:
            raise TypeError(f"{cls.__name__}.{f.name}: unsupported field type {t!r}")
    return tuple(out)


# --- encoding ---------------------------------------------------------------------------------------


def _encode_array(value: Any, spec: ArraySpec) -> dict:
    a = np.ascontiguousarray(value, dtype=spec.dtype)
    data = a.tobytes()
    if spec.compress:
        return {"dtype": spec.dtype, "shape": list(a.shape), "data": zlib.compress(data, 1), "zlib": True}
    return {"dtype": spec.dtype, "shape": list(a.shape), "data": data}


def to_dict(msg: Any) -> dict:
    """The wire map of a message (before msgpack)."""
    d = {}
    for name, kind, spec in msg._FIELDS:
        v = getattr(msg, name)
        if kind == _ARRAY:
            d[name] = _encode_array(v, spec)
        elif kind == _HEADER:
            d[name] = {"stamp": float(v.stamp), "seq": int(v.seq), "frame": v.frame}
        elif kind in (_FLOAT, _FLOAT_ANY):
            d[name] = float(v)
        elif kind == _INT:
            d[name] = int(v)
        elif kind == _STRLIST:
            d[name] = list(v)
        else:
            d[name] = v
    return d


def encode(msg: Any) -> tuple[bytes, str]:
    """(payload, encoding) of a message."""
    return msgpack.packb(to_dict(msg), use_bin_type=True), msg.ENCODING


# --- decoding ---------------------------------------------------------------------------------------


def parse_encoding(encoding: str | None) -> tuple[str, int] | None:
    """(type name, version) from 'application/msgpack;quadscout.<Type>/<version>', else None."""
    if not encoding or not encoding.startswith(ENCODING_PREFIX):
        return None
    rest = encoding[len(ENCODING_PREFIX):]
    name, _, ver = rest.partition("/")
    try:
        return name, int(ver)
    except ValueError:
        return None


SMALL_ARRAY = 16  # elements: up to here a Python loop checks finiteness faster than a numpy reduction (~2 µs)


def _decode_array(raw: Any, spec: ArraySpec, err) -> np.ndarray:
    # the usual case skips the map checks: exactly {dtype, shape, data} with the declared dtype and shape and
    # uncompressed bytes. Anything else is checked field by field, which says what is wrong. Both end in the
    # same size and finiteness checks. `err(reason)` makes the DecodeError (only called on failure).
    usual = (type(raw) is dict and len(raw) == 3 and raw.get("dtype") == spec.dtype
             and type(shape := raw.get("shape")) is list and type(data := raw.get("data")) is bytes
             and spec.fits(shape) and len(data) <= spec.max_bytes)
    if not usual:
        data, shape = _checked_array_map(raw, spec, err)
    if len(data) % spec.np_dtype.itemsize:
        raise err(f"{len(data)} bytes is not a whole number of {spec.dtype} elements (truncated?)")
    a = np.frombuffer(data, dtype=spec.np_dtype)  # flat: a view on the payload's bytes, no copy
    if a.size != (spec.size if usual and spec.size is not None else math.prod(shape)):
        raise err(f"{a.size} elements for shape {tuple(shape)} (truncated?)")
    if spec.check_finite and not (all(map(math.isfinite, a.tolist())) if a.size <= SMALL_ARRAY
                                  else np.isfinite(a).all()):
        raise err("contains NaN or inf")
    return a.reshape(shape) if len(shape) != 1 else a


def _checked_array_map(raw: Any, spec: ArraySpec, err) -> tuple[bytes, list[int]]:
    """(data, shape) of an array map after every check of its form (zlib data decompressed)."""
    if not isinstance(raw, dict):
        raise err("expected an array map {dtype, shape, data}")
    extra = raw.keys() - {"dtype", "shape", "data", "zlib"}
    if extra:
        raise err(f"unknown array keys {sorted(extra)}")
    dtype, shape, data = raw.get("dtype"), raw.get("shape"), raw.get("data")
    if dtype != spec.dtype:
        raise err(f"dtype {dtype!r}, expected {spec.dtype!r}")
    if not isinstance(shape, list) or not all(isinstance(n, int) and n >= 0 for n in shape):
        raise err(f"shape {shape!r} is not a list of sizes")
    if len(shape) != len(spec.shape) or any(w is not None and w != n for w, n in zip(spec.shape, shape, strict=True)):
        raise err(f"shape {tuple(shape)}, expected {tuple('N' if w is None else w for w in spec.shape)}")
    if not isinstance(data, bytes):
        raise err("data is not bytes")
    # the declared size, checked before anything is inflated: the shape is what the message says it carries
    declared = math.prod(shape) * spec.np_dtype.itemsize
    if declared > spec.max_bytes:
        raise err(f"shape {tuple(shape)} is {declared} bytes, more than this field's limit of {spec.max_bytes}")
    zl = raw.get("zlib", False)
    if type(zl) is not bool:
        raise err(f"zlib {zl!r} is not true or false")
    if zl:
        data = _inflate(data, declared, err)
    return data, shape


def _inflate(data: bytes, declared: int, err) -> bytes:
    """zlib `data` inflated to at most `declared` bytes: more (a zlib bomb), less or corrupt is an error."""
    d = zlib.decompressobj()
    try:
        out = d.decompress(data, declared)  # never more than `declared` bytes, whatever the stream holds
        if not d.eof and d.unconsumed_tail and d.decompress(d.unconsumed_tail, 1):
            raise err(f"zlib data inflates to more than the {declared} bytes its shape declares")
        if not d.eof:
            raise err("zlib data is truncated")
    except zlib.error as e:
        raise err(f"zlib data is corrupt ({e})") from None
    if d.unused_data:
        raise err(f"{len(d.unused_data)} bytes after the end of the zlib stream")
    return out


def _scalar_ok(v: Any) -> bool:
    if isinstance(v, float):
        return math.isfinite(v)
    return isinstance(v, int | str | bool)


def from_dict(cls: type, d: Any, key: str = "?") -> Any:
    """Validate a wire map and build the message; raises DecodeError."""
    tname = cls.TYPE

    def error(name: str):
        return lambda reason: DecodeError(key, tname, name, reason)

    if not isinstance(d, dict):
        raise DecodeError(key, tname, "<payload>", f"expected a map, got {type(d).__name__}")
    if len(d) != len(cls._FIELDS) or any(k not in d for k, _, _ in cls._FIELDS):
        names = {n for n, _, _ in cls._FIELDS}
        missing = sorted(names - d.keys())
        if missing:
            raise DecodeError(key, tname, missing[0], "missing field")
        unknown = sorted(str(k) for k in d.keys() - names)
        raise DecodeError(key, tname, unknown[0], "unknown field")
    kwargs = {}
    for name, kind, spec in cls._FIELDS:
        v = d[name]
        if kind == _FLOAT:
            if type(v) is float:
                if v - v != 0.0:  # NaN or inf
                    raise DecodeError(key, tname, name, "NaN or inf")
            elif type(v) is int:
                v = float(v)
            else:
                raise DecodeError(key, tname, name, f"expected a number, got {type(v).__name__}")
        elif kind == _FLOAT_ANY:
            if type(v) not in (float, int):
                raise DecodeError(key, tname, name, f"expected a number, got {type(v).__name__}")
            v = float(v)
        elif kind == _ARRAY:
            v = _decode_array(v, spec, error(name))
        elif kind == _HEADER:
            if not isinstance(v, dict) or v.keys() != {"stamp", "seq", "frame"}:
                raise DecodeError(key, tname, name, "expected {stamp, seq, frame}")
            st, sq, fr = v["stamp"], v["seq"], v["frame"]
            if type(st) not in (float, int) or not math.isfinite(st):
                raise DecodeError(key, tname, "header.stamp", "expected a finite number")
            if type(sq) is not int or type(fr) is not str:
                raise DecodeError(key, tname, "header.seq/frame", "expected an int seq and a str frame")
            v = Header(float(st), sq, fr)
        elif kind == _INT:
            if type(v) is not int:
                raise DecodeError(key, tname, name, f"expected an integer, got {type(v).__name__}")
        elif kind == _BOOL:
            if type(v) is not bool:
                raise DecodeError(key, tname, name, f"expected a bool, got {type(v).__name__}")
        elif kind == _STR:
            if type(v) is not str:
                raise DecodeError(key, tname, name, f"expected a string, got {type(v).__name__}")
        elif kind == _DICT:
            if not isinstance(v, dict) or not all(
                isinstance(k, str) and (_scalar_ok(x) or (isinstance(x, dict) and all(
                    isinstance(k2, str) and _scalar_ok(x2) for k2, x2 in x.items()))) for k, x in v.items()):
                raise DecodeError(key, tname, name, "expected a map of names to finite scalars (or maps of them)")
        elif kind == _STRLIST and (not isinstance(v, list) or not all(isinstance(x, str) for x in v)):
            raise DecodeError(key, tname, name, "expected a list of strings")
        kwargs[name] = v
    msg = cls(**kwargs)
    check = getattr(msg, "check", None)
    if check is not None:
        try:
            check()
        except ValueError as e:
            fname, _, reason = str(e).partition(": ")
            raise DecodeError(key, tname, fname, reason or str(e)) from None
    return msg


def expected_type(topic: str) -> type | None:
    """The message type a topic carries, or None for a topic no schema covers."""
    t = TOPIC_TYPES.get(topic)
    if t is None:
        group = topic.split("/", 1)[0]
        t = GROUP_TYPES.get(group)
    return t


def decode(key: str, payload: bytes, encoding: str | None, expected: type | None = None) -> Any:
    """Decode and validate a payload received on `key`.

    `expected` is the type the key carries (looked up from the key's topic when None). Raises DecodeError.
    """
    if expected is None:
        try:
            _, topic = keys.split_key(key)
        except ValueError:
            topic = ""
        expected = expected_type(topic)
    parsed = parse_encoding(encoding)
    if parsed is None:
        if expected is None:
            raise DecodeError(key, "?", "<encoding>", f"not a quadscout encoding: {encoding!r}")
        raise DecodeError(key, expected.TYPE, "<encoding>", f"not a quadscout encoding: {encoding!r}")
    name, version = parsed
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise DecodeError(key, name, "<payload>", f"{len(payload)} bytes, more than the limit of {MAX_PAYLOAD_BYTES}")
    cls = REGISTRY.get(name)
    if cls is None:
        raise DecodeError(key, name, "<encoding>", "unknown message type")
    if expected is not None and cls is not expected:
        raise DecodeError(key, name, "<encoding>", f"this key carries {expected.TYPE}, not {name}")
    if version != cls.VERSION:
        raise DecodeError(key, name, "<encoding>", f"version {version}, this build reads version {cls.VERSION}")
    try:
        d = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as e:  # msgpack raises several unrelated classes for bad input
        raise DecodeError(key, name, "<payload>", f"not valid msgpack ({type(e).__name__}: {e})") from None
    return from_dict(cls, d, key)


def summarize(msg: Any) -> dict:
    """A JSON-friendly view of a message: arrays summarised by shape and min/max (for `quadscout echo`)."""
    out: dict[str, Any] = {}
    for name, kind, _ in msg._FIELDS:
        v = getattr(msg, name)
        if kind == _ARRAY:
            a = np.asarray(v)
            if a.size == 0:
                out[name] = f"{a.dtype.str}{list(a.shape)}"
            elif a.size <= 9:
                out[name] = np.round(a.astype(float), 4).tolist()
            else:
                out[name] = f"{a.dtype.str}{list(a.shape)} min={a.min():.4g} max={a.max():.4g}"
        elif kind == _HEADER:
            out[name] = {"stamp": round(v.stamp, 6), "seq": v.seq, "frame": v.frame}
        else:
            out[name] = v
    return out


def from_json(cls: type, obj: Any, key: str = "<json>", *, fill_defaults: bool = False) -> Any:
    """Build a message from JSON-like input (lists for arrays, header optional), validated like the wire.

    A field left out is an error, except the header (the type's own default frame, stamp 0) and the fields
    whose default means "absent" (NaN, an empty list). With `fill_defaults` (`quadscout pub`) every field
    left out takes its schema default, as `ros2 topic pub` does. Every missing and unknown field is named in
    one DecodeError, not the first only.
    """
    if not isinstance(obj, dict):
        raise DecodeError(key, cls.TYPE, "<json>", f"expected a JSON object of fields, got {type(obj).__name__}")
    defaults = schema_defaults(cls)
    names = [n for n, _, _ in cls._FIELDS]
    missing = [n for n, kind, spec in cls._FIELDS if n not in obj and not (
        kind in (_HEADER, _FLOAT_ANY) or (kind == _ARRAY and None in spec.shape)
        or (fill_defaults and n in defaults))]
    unknown = sorted(str(k) for k in set(obj) - set(names))
    if missing or unknown:
        bad = missing + unknown
        both = bool(missing and unknown)
        reasons = []
        if missing:
            reasons.append("missing" + (f" {', '.join(missing)}" if both else " field" + "s" * (len(missing) > 1))
                           + f" (every field: `quadscout show {cls.TYPE}`)")
        if unknown:
            reasons.append("unknown" + (f" {', '.join(unknown)}" if both else " field" + "s" * (len(unknown) > 1))
                           + f" (fields: {', '.join(names)})")
        raise DecodeError(key, cls.TYPE, bad[0] if len(bad) == 1 else "{" + ", ".join(bad) + "}",
                          "; ".join(reasons))
    d: dict[str, Any] = {}
    for name, kind, spec in cls._FIELDS:
        v = obj[name] if name in obj else defaults[name]
        if kind == _ARRAY:
            try:
                a = np.asarray(v, dtype=spec.dtype)
            except (TypeError, ValueError) as e:
                raise DecodeError(key, cls.TYPE, name, f"not an array of {spec.dtype} ({e})") from None
            d[name] = _encode_array(a, spec)
        elif kind == _HEADER:
            h = defaults[name]
            given = v if name in obj else {}
            if not isinstance(given, dict) or set(given) - {"stamp", "seq", "frame"}:
                raise DecodeError(key, cls.TYPE, name, "expected an object with stamp, seq and frame (each optional)")
            d[name] = {"stamp": given.get("stamp", h.stamp), "seq": given.get("seq", h.seq),
                       "frame": given.get("frame", h.frame)}
        else:
            d[name] = v
    return from_dict(cls, d, key)


def schema_defaults(cls: type) -> dict[str, Any]:
    """field → the value a message of type `cls` has when the field is not given (its dataclass default)."""
    out = {}
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            out[f.name] = f.default_factory()
    return out


def field_notes(cls: type) -> dict[str, str]:
    """field → the comment that documents it in the class body (unit, frame, meaning): the comment at the end
    of its line, after any comment lines right above it. '' where there is none. Read from the source, so the
    schema's one description of a field is its comment."""
    import inspect
    import io
    import tokenize

    sample = getattr(cls, "SAMPLE", None)
    if sample is not None:  # a batch (made by batch(), no source of its own): its sample's notes, row by row
        own = field_notes(sample)
        own.update(header="the newest sample's stamp, the samples' frame", stamps="sim time of each sample, s",
                   progress="the producer's progress report it carries (s); NaN between reports",
                   seqs="the report's topic → header.seq of its last message")
        return {n: own.get(n, "") for n, _, _ in cls._FIELDS}
    try:
        src = inspect.getsource(cls)
    except (OSError, TypeError):  # no source (a frozen build): the notes are not essential
        return {n: "" for n, _, _ in cls._FIELDS}
    fields = {n for n, _, _ in cls._FIELDS}
    notes: dict[str, str] = {}
    above: list[str] = []  # comment lines right above the current line
    trailing: list[str] = []  # comments inside the current logical line
    line: list[tokenize.TokenInfo] = []  # its code tokens
    prev = None
    for tok in tokenize.generate_tokens(io.StringIO(src).readline):
        if tok.type == tokenize.COMMENT:
            (trailing if line else above).append(tok.string.lstrip("#").strip())
        elif tok.type == tokenize.NL and not line and prev is not None and prev.type != tokenize.COMMENT:
            above = []  # a blank line: the comments above belong to nothing below
        elif tok.type == tokenize.NEWLINE:
            if len(line) > 1 and line[0].type == tokenize.NAME and line[0].string in fields and line[1].string == ":":
                notes[line[0].string] = " ".join(above + trailing)
            above, trailing, line = [], [], []
        elif tok.type not in (tokenize.NL, tokenize.INDENT, tokenize.DEDENT):
            line.append(tok)
        prev = tok
    return {n: notes.get(n, "") for n, _, _ in cls._FIELDS}


def peek_header(payload: bytes) -> Header | None:
    """The header of a payload without decoding the rest (its arrays are skipped, not copied); None when the
    payload is not a map with a well-formed header (for tools that only need stamps, like `quadscout hz`)."""
    u = msgpack.Unpacker(raw=False)
    u.feed(payload)
    try:
        for _ in range(u.read_map_header()):
            if u.unpack() == "header":
                h = u.unpack()
                return Header(float(h["stamp"]), int(h["seq"]), str(h["frame"]))
            u.skip()
    except Exception:  # anything not shaped like our messages (msgpack raises several unrelated classes)
        return None
    return None


def topics_of(cls: type) -> list[str]:
    """The topics (and `group/<name>` families) that carry type `cls`."""
    return [t for t, c in TOPIC_TYPES.items() if c is cls] + [f"{g}/<name>" for g, c in GROUP_TYPES.items()
                                                            if c is cls]


def _type_text(kind: int, spec: Any) -> str:
    if kind == _ARRAY:
        shape = "×".join("N" if n is None else str(n) for n in spec.shape)
        return f"array {spec.dtype} [{shape}]" + ("" if spec.finite else ", NaN allowed") + (
            ", zlib" if spec.compress else "")
    return {_FLOAT: "float", _FLOAT_ANY: "float (NaN/inf allowed)", _INT: "int", _BOOL: "bool", _STR: "str",
            _HEADER: "Header", _DICT: "map", _STRLIST: "list[str]"}[kind]


def default_text(v: Any) -> str:
    """A field's value as `quadscout show` and docs/messages.md write it (JSON-like; zero arrays shortened)."""
    if isinstance(v, np.ndarray):
        if v.size == 0:
            return "[]"
        if not v.any():
            return f"zeros {list(v.shape)}" if v.ndim > 1 else str([0.0] * v.size if v.dtype.kind == "f" else [0] * v.size)
        return str(v.tolist())
    if isinstance(v, str):
        return json_text(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


def json_text(v: Any) -> str:
    import json

    return json.dumps(v, ensure_ascii=False)


def describe(cls: type) -> str:
    """What `quadscout show TYPE` prints: the type, its topics, its docstring, and per field the type, the
    default (what `quadscout pub` fills in) and the note (unit, frame, meaning) from the schema."""
    doc = " ".join((cls.__doc__ or "").split())
    defaults, notes = schema_defaults(cls), field_notes(cls)
    rows: list[tuple[str, str, str, str]] = []
    for name, kind, spec in cls._FIELDS:
        if kind == _HEADER:
            h = defaults[name]
            rows += [(f"{name}.stamp", "float", default_text(h.stamp), "sim time, s"),
                     (f"{name}.seq", "int", str(h.seq), "set by the publisher, per topic"),
                     (f"{name}.frame", "str", default_text(h.frame), notes.get(name, ""))]
            continue
        rows.append((name, _type_text(kind, spec), default_text(defaults.get(name, "—")), notes.get(name, "")))
    head = ("field", "type", "default", "unit, frame, meaning")
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(3)]
    out = [f"{cls.TYPE} (version {cls.VERSION}), encoding {cls.ENCODING}",
           f"topics: {', '.join(topics_of(cls)) or '—'}", "", doc, ""]
    for r in [head, *rows]:
        out.append("  ".join(c.ljust(w) for c, w in zip(r[:3], widths, strict=True)) + "  " + r[3])
    return "\n".join(line.rstrip() for line in out)
# --- batches ---------------------------------------------------------------------------------------


def batch(type_name: str, sample_cls: type, doc: str, version: int = 1) -> type:
    """A message type carrying samples of `sample_cls` as rows, oldest first.

    Its fields: `header` (stamp = the newest sample's, the samples' frame), `stamps` (sim time of each sample,
    s, increasing) and one field per field of the sample with one row per sample (a float, bool or int
    becomes an array of N). The lockstep runtime publishes a producer's samples of a batch topic as one such
    message per progress report and hands them to subscribers one sample at a time (common/node.py): a
    sensor still samples at its rate, and its consumer still handles every sample at its own stamp.
    """
    frame = sample_cls().header.frame
    shared: list[str] = []
    fields: list[tuple[str, type, Any]] = [
        ("header", Header, field(default_factory=lambda: Header(frame=frame))),
        ("stamps", np.ndarray, array("<f8", (None,)))]
    columns = []
    for name, kind, spec in sample_cls._FIELDS:
        if kind == _HEADER:
            continue
        if kind == _ARRAY:
            col = array(spec.dtype, (None, *spec.shape), finite=spec.finite)
        elif kind in (_FLOAT, _FLOAT_ANY):
            col = array("<f8", (None,), finite=kind == _FLOAT)
        elif kind == _BOOL:
            col = array("|b1", (None,))
        elif kind == _INT:
            col = array("<i8", (None,))
        elif kind == _STRLIST:  # names (of a state vector, say): one list for the batch, every sample's
            fields.append((name, list[str], field(default_factory=list)))
            shared.append(name)
            continue
        else:
            raise TypeError(f"{sample_cls.__name__}.{name}: a batch cannot carry this field")
        fields.append((name, np.ndarray, col))
        columns.append((name, kind == _ARRAY))
    # The producer's progress report rides on the batch it publishes at each report (lockstep): every input
    # stamped ≤ `progress` (s) is finished, and `seqs` holds the seq of its last message on each topic, as in
    # Progress. NaN and {} on a batch that goes out between reports (or without lockstep).
    fields += [("progress", float, nonfinite()), ("seqs", dict[str, Any], field(default_factory=dict))]
    cls = dataclasses.make_dataclass(type_name, fields, namespace={
        "__doc__": doc, "__module__": __name__, "check": _check_batch, "samples": _samples_of_batch,
        "of": classmethod(_batch_of), "snapshot": classmethod(_snapshot)})
    cls.SAMPLE = sample_cls
    cls._COLUMNS = tuple(columns)  # (field, is an array in the sample)
    cls._SHARED = tuple(shared)  # fields every sample of a batch has alike (one value in the batch)
    return _register(cls, type_name, version)


def same_batch(kind: type, a: Any, b: Any) -> bool:
    """Whether samples `a` and `b` can share a batch of `kind`: one frame, the same shared fields."""
    return a.header.frame == b.header.frame and all(getattr(a, n) == getattr(b, n) for n in kind._SHARED)


def as_sent(topic: str, msg: Any) -> Any:
    """`msg` as it goes out on `topic`: one sample of a batch topic (a PoseEstimate on state/pose) becomes a
    batch of one, anything else stays as it is (for what publishes without a Bus: tests, bridges)."""
    kind = TOPIC_TYPES.get(topic)
    if kind is not None and type(msg) is getattr(kind, "SAMPLE", None):
        return kind.of([msg])
    return msg


def each_sample(msg: Any) -> list:
    """The samples of a batch message, or [msg] for any other (for tools that show samples one by one)."""
    return msg.samples() if hasattr(msg, "SAMPLE") else [msg]


def _check_batch(self: Any) -> None:
    n = len(self.stamps)
    if n == 0 and not math.isfinite(self.progress):
        raise ValueError("stamps: an empty batch that carries no progress report")
    for name, _ in self._COLUMNS:
        rows = len(getattr(self, name))
        if rows != n:
            raise ValueError(f"{name}: {rows} rows for {n} stamps")
    if n > 1 and not (self.stamps[1:] > self.stamps[:-1]).all():
        raise ValueError("stamps: not increasing")
    if n and self.stamps[-1] != self.header.stamp:
        raise ValueError(f"stamps: the newest ({self.stamps[-1]}) is not header.stamp ({self.header.stamp})")
    if hasattr(self.SAMPLE, "check"):  # each sample's own rules (a PoseEstimate's covariance for its names)
        for sample in self.samples():
            sample.check()


def _samples_of_batch(self: Any) -> list:
    """The samples, oldest first: each with a header (its stamp, the batch's seq and frame); its arrays are
    rows of the batch's (read-only views, no copies)."""
    cached = self.__dict__.get("_samples")
    if cached is not None and cached[0] == self.header.seq:
        return cached[1]
    seq, frame = self.header.seq, self.header.frame
    cols = [getattr(self, name) if is_array else getattr(self, name).tolist() for name, is_array in self._COLUMNS]
    shared = {name: getattr(self, name) for name in self._SHARED}
    make = self.SAMPLE
    out = [make(Header(t, seq, frame), *row, **shared) for t, *row in zip(self.stamps.tolist(), *cols, strict=True)]
    self.__dict__["_samples"] = (seq, out)  # the decoder's check built them already: built once per message
    return out


def _snapshot(cls: type, sample: Any) -> Any:
    """A copy of `sample` to keep until its batch goes out: its arrays copied, so the publisher may go on
    changing its own (a sample is taken as it is when published, as an encoded message would be)."""
    h = sample.header
    values = [np.array(getattr(sample, name)) if is_array else getattr(sample, name) for name, is_array in cls._COLUMNS]
    shared = {name: list(getattr(sample, name)) for name in cls._SHARED}
    return cls.SAMPLE(Header(h.stamp, 0, h.frame), *values, **shared)


def _batch_of(cls: type, samples: list, stamp: float | None = None) -> Any:
    """The batch of `samples` (oldest first, one frame); with none, an empty batch stamped `stamp`."""
    specs = {name: spec for name, _, spec in cls._FIELDS}
    cols = {}
    for name, _ in cls._COLUMNS:
        spec = specs[name]
        if samples:
            cols[name] = np.array([getattr(s, name) for s in samples], dtype=spec.np_dtype)
        else:
            cols[name] = np.zeros((0, *(0 if n is None else n for n in spec.shape[1:])), spec.np_dtype)
    if not samples:
        return cls(Header(float(stamp), 0, cls().header.frame), np.zeros(0), **cols)
    cols.update({name: list(getattr(samples[0], name)) for name in cls._SHARED})
    last = samples[-1].header
    return cls(Header(float(last.stamp), 0, last.frame), np.array([s.header.stamp for s in samples], float), **cols)


# --- the message types ------------------------------------------------------------------------------


def _vec(n: int) -> Any:
    return array("<f8", (n,))


@message("Clock")
class Clock:
    """sim/clock: sim time (header.stamp) and the real-time factor achieved over the last second."""

    header: Header = field(default_factory=Header)
    real_time_factor: float = 0.0  # sim s per wall s over the last second
@message("Progress")
class Progress:
    """sync/<service>: the service has finished every input stamped ≤ header.stamp (lockstep)."""

    header: Header = field(default_factory=Header)
    service: str = ""
    # topic → header.seq of the last message the service published on it before this report. Zenoh keeps
    # order per key, not across keys, so a receiver applies the report only once it has those messages.
    seqs: dict[str, Any] = field(default_factory=dict)


@message("ArmCommand")
class ArmCommand:
    """cmd/arm: motors on (true) or off."""

    header: Header = field(default_factory=Header)
    arm: bool = False  # true: motors on
@message("VelocityCommand")
class VelocityCommand:
    """cmd/vel and nav/velocity: linear velocity (m/s) and yaw rate (rad/s).

    header.frame is "body" (FLU, yaw-only heading frame, like hector's cmd_vel: the default for cmd/vel) or
    "world" (ENU; reactive navigators may use it on nav/velocity).
    """

    header: Header = field(default_factory=lambda: Header(frame="body"))
    vx: float = 0.0  # m/s, in header.frame
    vy: float = 0.0  # m/s, in header.frame
    vz: float = 0.0  # m/s, up
    yaw_rate: float = 0.0  # rad/s, counter-clockwise
    heading: float = nonfinite()  # nav/velocity only: a heading to turn to (rad, world), NaN = use yaw_rate
    altitude: float = nonfinite()  # nav/velocity only: an altitude to hold (m), NaN = the operating altitude

    def check(self) -> None:
        if self.header.frame not in ("body", "world"):
            raise ValueError(f"header.frame: {self.header.frame!r}, expected 'body' or 'world'")


@sample
class Truth:
    """One state of the simulated vehicle (ground truth, read by sensors and metrics only)."""

    header: Header = field(default_factory=Header)
    position: np.ndarray = _vec(3)  # world, m
    orientation: np.ndarray = array("<f8", (4,))  # quaternion (x, y, z, w), body→world
    velocity: np.ndarray = _vec(3)  # world, m/s
    acceleration: np.ndarray = _vec(3)  # world, m/s² (true linear acceleration, gravity not included)
    angular_rate: np.ndarray = _vec(3)  # body FLU, rad/s
    armed: bool = False  # motors on
@message("Collision")
class Collision:
    """sim/collision: one contact of the vehicle with the world."""

    header: Header = field(default_factory=Header)
    position: np.ndarray = _vec(3)  # world, m
    other: str = ""  # what was hit, e.g. "wall 3"
    speed: float = 0.0  # m/s at the moment of contact
    count: int = 0  # collisions so far in this run


@sample
class Imu:
    """One IMU sample: specific force (m/s², body FLU) and angular rate (rad/s, body FLU), plus AHRS attitude (rad)."""

    header: Header = field(default_factory=lambda: Header(frame="body"))
    specific_force: np.ndarray = _vec(3)  # body FLU, m/s² (gravity included: ≈ +9.81 z at rest)
    angular_rate: np.ndarray = _vec(3)  # body FLU, rad/s
    roll: float = 0.0  # AHRS attitude, rad
    pitch: float = 0.0  # AHRS attitude, rad
    yaw: float = 0.0  # AHRS yaw: drifts


TruthBatch = batch("TruthBatch", Truth, """sim/truth: the sim's ground-truth states since its last progress report
(Truth's fields, one row per state at `truth_hz`); read by sensors and metrics only.""")

ImuBatch = batch("ImuBatch", Imu, """sensor/imu: the IMU samples since the sensors' last progress report (Imu's
fields, one row per sample at the IMU's rate: specific force m/s² and angular rate rad/s in body FLU, AHRS roll,
pitch and yaw in rad), as autopilots publish their IMU samples in batches.""")


@message("LaserScan")
class LaserScan:
    """sensor/scan: ranges (m) of beams at angle_min + i * angle_increment (rad, laser frame ≈ body FLU).

    A beam with no return reads range_max.
    """

    header: Header = field(default_factory=lambda: Header(frame="laser"))
    angle_min: float = 0.0  # rad, the first beam's angle
    angle_increment: float = 0.0  # rad between beams
    range_min: float = 0.0  # m
    range_max: float = 0.0  # m; a beam with no return reads this
    ranges: np.ndarray = array("<f4", (None,))  # m, one per beam
    def check(self) -> None:
        if not self.range_max > self.range_min >= 0.0:
            raise ValueError(f"range_max: {self.range_max} must exceed range_min {self.range_min} ≥ 0")
        if self.angle_increment <= 0.0 and len(self.ranges) > 1:
            raise ValueError("angle_increment: must be positive")

    def angles(self) -> np.ndarray:
        """Every beam's angle (rad, laser frame): angle_min + i * angle_increment."""
        return self.angle_min + self.angle_increment * np.arange(len(self.ranges))


@message("Range")
class Range:
    """sensor/sonar: one range (m) along the sensor axis (down), with the sensor's limits."""

    header: Header = field(default_factory=lambda: Header(frame="sonar"))
    range: float = 0.0  # m, along the sensor axis (down)
    min_range: float = 0.0  # m
    max_range: float = 0.0  # m
    field_of_view: float = 0.0  # rad, full cone angle


@message("UwbRanges")
class UwbRanges:
    """sensor/uwb: two-way ranges (m) to the anchors heard this cycle."""

    header: Header = field(default_factory=Header)
    anchor_ids: np.ndarray = array("<i4", (None,))  # ids of the anchors heard
    ranges: np.ndarray = array("<f8", (None,))  # m, one per anchor id
    def check(self) -> None:
        if self.anchor_ids.shape != self.ranges.shape:
            raise ValueError(f"ranges: {len(self.ranges)} ranges for {len(self.anchor_ids)} anchor ids")


@message("UwbAnchors")
class UwbAnchors:
    """sensor/uwb_anchors (latched): anchor ids and positions (world, m)."""

    header: Header = field(default_factory=Header)
    anchor_ids: np.ndarray = array("<i4", (None,))  # anchor ids
    positions: np.ndarray = array("<f8", (None, 3))  # world, m, one row per id
    def check(self) -> None:
        if len(self.anchor_ids) != len(self.positions):
            raise ValueError(f"positions: {len(self.positions)} positions for {len(self.anchor_ids)} ids")


@sample
class PoseEstimate:
    """One state estimate. Position (m) and velocity (m/s) in the world, attitude (rad).

    covariance is the filter's full state covariance; `state_names` names its rows (e.g. "x", "vx", "yaw").
    """

    header: Header = field(default_factory=Header)
    position: np.ndarray = _vec(3)  # world, m
    velocity: np.ndarray = _vec(3)  # world, m/s
    roll: float = 0.0  # rad
    pitch: float = 0.0  # rad
    yaw: float = 0.0  # rad, world, counter-clockwise from +x
    covariance: np.ndarray = array("<f8", (None, None))  # the filter's state covariance, rows as state_names
    state_names: list[str] = field(default_factory=list)  # the state's components, e.g. "x", "vx", "yaw"
    def check(self) -> None:
        n = len(self.state_names)
        if self.covariance.shape != (n, n):
            raise ValueError(f"covariance: shape {self.covariance.shape} for {n} state names")


PoseEstimateBatch = batch("PoseEstimateBatch", PoseEstimate, """state/pose (the estimator's state, at its
pose_rate) and state/vehicle_pose (a real autopilot's own estimate): the poses since the producer's last
progress report (PoseEstimate's fields, one row per pose: position m and velocity m/s in the world, roll,
pitch, yaw rad, the filter's full covariance; `state_names`, naming its rows, once for the batch).""")


@message("UwbFix")
class UwbFix:
    """state/uwb_fix: the trilateration position fix (world, m) with its covariance, for debugging."""

    header: Header = field(default_factory=Header)
    position: np.ndarray = _vec(3)  # world, m
    covariance: np.ndarray = array("<f8", (3, 3))  # m²
    n_ranges: int = 0  # ranges used
    residual: float = 0.0  # RMS range residual, m


@message("SlamPose", version=2)
class SlamPose:
    """slam/pose: the scan-matched pose (world, m / rad) and its 3x3 covariance over (x, y, yaw).

    `correction` counts the times the mapper moved its map onto the pose graph's corrected poses (a loop
    closed, the UWB priors pulled the map): between two poses of different `correction` the map frame
    jumped, so their difference is that jump and the motion, not the motion alone."""

    header: Header = field(default_factory=Header)
    x: float = 0.0  # world, m
    y: float = 0.0  # world, m
    yaw: float = 0.0  # rad, world
    covariance: np.ndarray = array("<f8", (3, 3))  # over (x, y, yaw): m², rad²
    score: float = 0.0  # match quality in [0, 1]
    correction: int = 0  # map corrections so far (a new value: the map frame jumped)


@message("OccupancyGrid")
class OccupancyGrid:
    """map/grid: int8 occupancy (−1 unknown, 0–100), shape (height, width), indexed [iy, ix]; zlib-compressed."""

    header: Header = field(default_factory=Header)
    resolution: float = 0.05  # m per cell
    origin_x: float = 0.0  # world x of cell (0, 0)'s corner, m
    origin_y: float = 0.0  # world y of cell (0, 0)'s corner, m
    # (height, width): −1 unknown, 0–100 %; 64 MiB: the mapper's largest grid (max_size 400 m at 0.05 m is
    # 8000 x 8000 cells)
    data: np.ndarray = array("<i1", (None, None), compress=True, max_bytes=64 * 2**20)

    def check(self) -> None:
        if self.resolution <= 0:
            raise ValueError("resolution: must be positive")


@message("NavGoal")
class NavGoal:
    """nav/goal: fly through `waypoints` (world x, y in m; the last is the destination) at `altitude` (m)."""

    header: Header = field(default_factory=Header)
    goal_id: int = 0
    waypoints: np.ndarray = array("<f8", (None, 2))  # world x, y, m; the last is the destination
    altitude: float = nonfinite()  # m; NaN = the vehicle's operating altitude
    final_yaw: float = nonfinite()  # rad; NaN = any heading


@message("NavStatus")
class NavStatus:
    """nav/status: what the navigator is doing, and whether exploration is done (with the reason)."""

    header: Header = field(default_factory=Header)
    algorithm: str = ""
    state: str = ""
    done: bool = False
    reason: str = ""
    goal_id: int = 0
    visited: int = 0
    to_visit: int = 0
    dropped: int = 0
    return_path: np.ndarray = array("<f8", (None, 2))  # when done: a planned path home (world x, y; m)


@message("FlightStatus")
class FlightStatus:
    """flight/status: the flight controller's state machine, its destination and the last outcome."""

    header: Header = field(default_factory=Header)
    state: str = "GroundAtRest"
    mode: str = ""  # what it follows: "", "mission", "navigation"
    goal_id: int = 0
    mission_seq: int = 0  # seq of the last mission command taken
    outcome: str = ""  # "", "DestinationReached", "DestinationNotReached", ...
    destination: np.ndarray = array("<f8", (3,), finite=False)  # NaN when none
    position: np.ndarray = array("<f8", (3,), finite=False)  # the pose it flies by (world, m); NaN before one
    armed: bool = False
    pose_stale: bool = False


@message("MissionCommand")
class MissionCommand:
    """mission/command: what the flight controller should do next."""

    COMMANDS: ClassVar[tuple[str, ...]] = ("takeoff", "navigate", "goto", "hold", "land")
    header: Header = field(default_factory=Header)
    command: str = "hold"
    seq: int = 0  # the mission's command number: a repeat has the same seq
    waypoints: np.ndarray = array("<f8", (None, 2))  # for goto: a path (world x, y; m), the last the target
    altitude: float = nonfinite()  # m; NaN = the vehicle's operating altitude

    def check(self) -> None:
        if self.command not in self.COMMANDS:
            raise ValueError(f"command: {self.command!r}, expected one of {self.COMMANDS}")


@message("MissionStatus", version=2)
class MissionStatus:
    """mission/status: the mission's phase and, once it has ended, why; with what a restarted mission resumes
    from (its home and when the phase began). Version 2 added `home` and `phase_started`."""

    header: Header = field(default_factory=Header)
    phase: str = "idle"
    ended: bool = False
    success: bool = False
    reason: str = ""
    elapsed: float = 0.0  # s of sim time since take-off
    home: np.ndarray = array("<f8", (2,), finite=False)  # world x, y (m) it took off from; NaN before take-off
    phase_started: float = 0.0  # sim time (s) the phase began


@message("Heartbeat")
class Heartbeat:
    """status/<service>: health at 1 Hz: message counts per topic, decode errors per key, service counters."""

    header: Header = field(default_factory=Header)
    service: str = ""
    pid: int = 0
    uptime: float = 0.0  # wall s
    last_stamp: float = nonfinite()  # the last sim stamp processed (NaN before the first)
    msgs_in: dict[str, Any] = field(default_factory=dict)
    msgs_out: dict[str, Any] = field(default_factory=dict)
    decode_errors: dict[str, Any] = field(default_factory=dict)
    counters: dict[str, Any] = field(default_factory=dict)


@message("MetricsReport")
class MetricsReport:
    """metrics/*: named metric values of the run so far."""

    header: Header = field(default_factory=Header)
    values: dict[str, Any] = field(default_factory=dict)


TOPIC_TYPES: dict[str, type] = {
    keys.CMD_VEL: VelocityCommand,
    keys.CMD_ARM: ArmCommand,
    keys.SIM_TRUTH: TruthBatch,
    keys.SIM_CLOCK: Clock,
    keys.SIM_COLLISION: Collision,
    keys.SENSOR_IMU: ImuBatch,
    keys.SENSOR_SCAN: LaserScan,
    keys.SENSOR_SONAR: Range,
    keys.SENSOR_UWB: UwbRanges,
    keys.SENSOR_UWB_ANCHORS: UwbAnchors,
    keys.STATE_POSE: PoseEstimateBatch,
    keys.STATE_UWB_FIX: UwbFix,
    keys.STATE_VEHICLE_POSE: PoseEstimateBatch,
    keys.SLAM_POSE: SlamPose,
    keys.MAP_GRID: OccupancyGrid,
    keys.NAV_GOAL: NavGoal,
    keys.NAV_VELOCITY: VelocityCommand,
    keys.NAV_STATUS: NavStatus,
    keys.FLIGHT_STATUS: FlightStatus,
    keys.MISSION_COMMAND: MissionCommand,
    keys.MISSION_STATUS: MissionStatus,
}
GROUP_TYPES: dict[str, type] = {keys.STATUS_GROUP: Heartbeat, keys.SYNC_GROUP: Progress, "metrics": MetricsReport}


def json_schema(cls: type) -> dict:
    """A JSON Schema of a message type's wire map (what msgpack carries; arrays are {dtype, shape, data})."""
    props: dict[str, Any] = {}
    for name, kind, spec in cls._FIELDS:
        if spec is not None:  # an array field
            props[name] = {"type": "object", "description": "numpy array, little-endian bytes",
                           "properties": {"dtype": {"const": spec.dtype},
                                          "shape": {"type": "array", "items": {"type": "integer"},
                                                    "x-shape": [n if n is not None else "N" for n in spec.shape]},
                                          "data": {"type": "string", "contentEncoding": "binary"},
                                          "zlib": {"type": "boolean"}},
                           "required": ["dtype", "shape", "data"]}
            continue
        t = {_HEADER: {"type": "object", "properties": {"stamp": {"type": "number", "description": "sim time, s"},
                                                             "seq": {"type": "integer"},
                                                             "frame": {"type": "string"}}},
             _FLOAT: {"type": "number"}, _FLOAT_ANY: {"type": "number"}, _INT: {"type": "integer"},
             _BOOL: {"type": "boolean"}, _STR: {"type": "string"}, _DICT: {"type": "object"},
             _STRLIST: {"type": "array", "items": {"type": "string"}}}[kind]
        props[name] = t
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": f"quadscout.{cls.TYPE}/{cls.VERSION}",
            "description": (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else "",
            "type": "object", "properties": props, "required": list(props), "additionalProperties": False}


def markdown_reference() -> str:
    """docs/messages.md: every topic and type, generated from the schemas above."""
    out = ["# Messages", "",
           "Generated from `common/messages.py` by `markdown_reference()` (a test keeps this page equal to it;",
           "`quadscout show TYPE|TOPIC` prints one type's table).",
           "Every message is a msgpack map of its fields with a `header` {stamp (sim s), seq, frame}; arrays",
           "are {dtype, shape, data} with little-endian `data` (zlib-compressed where marked). The Zenoh",
           "encoding is `application/msgpack;quadscout.<Type>/<version>`. Floats and arrays must be finite",
           "unless marked. Units SI, angles rad, frames as in common/geometry.py. The default is the value a",
           "field takes when `quadscout pub` is not given it. A type whose fields change takes the next version",
           "(a decoder reads only its own); a new kind of message is a new type. A batch (`…Batch`) carries",
           "samples as rows: `stamps` (sim s) increasing, the newest = header.stamp, every other array one row",
           "per sample; subscribers get the samples one at a time.", "",
           "| topic | type | producer |", "|---|---|---|"]
    out += [f"| `{t}` | {c.TYPE} | {keys.PRODUCERS.get(t, '—')} |" for t, c in TOPIC_TYPES.items()]
    out += [f"| `{g}/<name>` | {c.TYPE} | {'every service' if g in ('status', 'sync') else 'metrics'} |"
            for g, c in GROUP_TYPES.items()]
    out.append("")
    for name, cls in sorted(REGISTRY.items()):
        doc = (cls.__doc__ or "").strip()
        defaults, notes = schema_defaults(cls), field_notes(cls)
        out += [f"## {name} (version {cls.VERSION})", "", " ".join(doc.split()), "",
                "| field | type | default | unit, frame, meaning |", "|---|---|---|---|"]
        for fname, k, spec in cls._FIELDS:
            default = (f"frame {default_text(defaults[fname].frame)}" if k == _HEADER
                       else default_text(defaults.get(fname, "—")))
            note = notes.get(fname, "").replace("|", "\\|")
            out.append(f"| `{fname}` | {_type_text(k, spec)} | `{default}` | {note} |")
        out.append("")
    return "\n".join(out)
