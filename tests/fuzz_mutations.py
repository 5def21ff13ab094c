"""Mutations of a valid file, drawn by hypothesis, for the parsers' property-based tests (test_parser_fuzz.py).

A mutated input (:func:`mutate`) is a valid file's bytes after up to three *structural* mutations (of the
format's nodes, keys or lines: deleted, duplicated, swapped, renamed, a value replaced by an out-of-range or
wrong-typed one) and then up to two *byte* mutations (truncated at any byte, a bit flipped, a byte replaced,
bytes inserted or deleted). A structural mutation of bytes that no longer parse in their own format leaves
them as they are.

Hypothesis draws one short byte string per example, the *program*, and :class:`Choices` reads the decisions
from it. One draw costs hypothesis about 0.6 ms, fifteen draws from ``st.data()`` about 4 ms (CPU, measured
here), which would put 10,000 examples per parser far past a CI budget of a minute; hypothesis still shrinks
a failing program, towards zero bytes, which picks the first option of the first choices.
"""

from __future__ import annotations

import copy
import json
import math
import random
import re
from collections.abc import Callable

from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from lxml import etree

#: One structural mutation of a file's bytes, deciding with the given choices: ``mutation(choose, data) -> data``.
Mutation = Callable[["Choices", bytes], bytes]

#: Nesting a recursive parser cannot follow (json's C scanner raises RecursionError at about 1000 levels).
DEEP = "[" * 20_000 + "]" * 20_000

#: Values put in place of a number or a field: out of range, non-finite, too long, or of the wrong type.
BAD_VALUES = (
    "-1", "0", "-0", "1e308", "-1e308", "1e999", "1e-320", "1000000000", "4294967296", "9223372036854775808",
    "1" * 5000, "nan", "NaN", "inf", "-inf", "Infinity", "-Infinity", "0x10", "1,5", "", "abc", '"1"', "null",
    "true", "[]", "{}", "[1]", "[[1, 2], [3, 4]]", " ".join(["1"] * 1000), DEEP,
)

_NUMBER_RE = re.compile(rb"-?[0-9]+(?:\.[0-9]*)?(?:[eE][-+]?[0-9]+)?")

#: Settings of every fuzz test: a fixed sequence of inputs (CI reproducible), no example database,
#: no deadline (a loaded machine must not fail a slow but finished example; hangs are bounded by the test).
FUZZ_SETTINGS = settings(
    derandomize=True,
    database=None,
    deadline=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)

#: Bytes of one example's program: the first decisions (how many mutations, the first ones and where);
#: hypothesis generates a byte string byte by byte, so a longer one would cost more than the parse.
PROGRAM_BYTES = 32
#: The strategy of the tests' one draw per example.
programs = st.binary(min_size=PROGRAM_BYTES, max_size=PROGRAM_BYTES)


class Choices:
    """Decisions read from a hypothesis-drawn program, 3 bytes each; once it is used up, from a random
    generator seeded with it (so an example is still a function of its program alone)."""

    def __init__(self, program: bytes) -> None:
        self._program = program
        self._at = 0
        self._rng: random.Random | None = None

    def below(self, n: int) -> int:
        """An integer in [0, n)."""
        if n <= 1:
            return 0
        if self._at + 3 <= len(self._program):
            self._at += 3
            return int.from_bytes(self._program[self._at - 3:self._at], "big") % n
        if self._rng is None:
            self._rng = random.Random(self._program)
        return self._rng.randrange(n)

    def pick(self, options):
        """One of a non-empty sequence."""
        return options[self.below(len(options))]


def mutate(choose: Choices, valid: bytes, structural: Mutation) -> bytes:
    """Bytes of ``valid`` after 0-3 ``structural`` (or number) mutations and 0-2 byte mutations, one at least."""
    data = valid
    n_structural = choose.below(4)
    for _ in range(n_structural):
        data = choose.pick((structural, replace_number))(choose, data)
    for _ in range(choose.below(3) if n_structural else 1 + choose.below(2)):
        data = byte_mutation(choose, data)
    return data


def byte_mutation(choose: Choices, data: bytes) -> bytes:
    """Truncated at any byte, or one bit flipped, one byte replaced, bytes inserted, a span deleted."""
    op = choose.pick(("truncate", "flip", "replace", "insert", "delete"))
    i = choose.below(len(data) + 1)
    if op == "truncate":
        return data[:i]
    if op == "insert":
        return data[:i] + bytes(choose.below(256) for _ in range(1 + choose.below(8))) + data[i:]
    if not data:
        return data
    i = min(i, len(data) - 1)
    if op == "flip":
        return data[:i] + bytes([data[i] ^ (1 << choose.below(8))]) + data[i + 1:]
    if op == "replace":
        return data[:i] + bytes([choose.below(256)]) + data[i + 1:]
    return data[:i] + data[i + 1 + choose.below(64):]


def replace_number(choose: Choices, data: bytes) -> bytes:
    """The first number from a chosen offset on (or the file's first) replaced by a bad value."""
    m = _NUMBER_RE.search(data, choose.below(len(data) + 1)) or _NUMBER_RE.search(data)
    if m is None:
        return data
    return data[:m.start()] + choose.pick(BAD_VALUES).encode() + data[m.end():]


# ---------------------------------------------------------------- XML (the object database)


def xml_mutation(choose: Choices, data: bytes) -> bytes:
    """One element of the XML deleted, duplicated, moved, renamed, or its text or tag swapped with another's."""
    try:
        root = etree.fromstring(data)
    except etree.XMLSyntaxError:
        return data
    elems = list(root.iter())
    elem, other = choose.pick(elems), choose.pick(elems)
    op = choose.pick(("delete", "duplicate", "move", "rename", "swap_tag", "swap_text", "text"))
    if elem is root and op in ("delete", "duplicate", "move"):
        op = "rename"
    if op == "delete":
        elem.getparent().remove(elem)
    elif op == "duplicate":
        elem.addnext(copy.deepcopy(elem))
    elif op == "move":
        if elem not in other.iterancestors() and other is not elem:
            other.append(elem)
    elif op == "rename":
        elem.tag = choose.pick(sorted({e.tag for e in elems} | {"_", "xml_node", "obj_count2"}))
    elif op == "swap_tag":
        elem.tag, other.tag = other.tag, elem.tag
    elif op == "swap_text":
        elem.text, other.text = other.text, elem.text
    else:
        elem.text = choose.pick(BAD_VALUES)
    return b'<?xml version="1.0"?>\n' + etree.tostring(root)


# ---------------------------------------------------------------- OpenCV FileStorage YAML (calibration)

_TOP_KEY_RE = re.compile(rb"^[A-Za-z_][A-Za-z0-9_]*:", re.M)
_MATRIX_FIELD_RE = re.compile(rb"^(\s+)(rows|cols|dt|data):[^\n]*", re.M)
#: Values for a matrix's rows, cols, dt or data: element types and element lists of the wrong kind or size.
_MATRIX_VALUES = (*BAD_VALUES, "d", "f", "i", "u", "s", "x", "dd", "3d", "[ 1., 2. ]",
                  "[ " + ", ".join(["1."] * 20) + " ]")


def yaml_mutation(choose: Choices, data: bytes) -> bytes:
    """One top-level node deleted, duplicated, swapped, renamed or made a scalar, or a matrix field changed."""
    starts = [m.start() for m in _TOP_KEY_RE.finditer(data)]
    if not starts:
        return data
    head = data[:starts[0]]
    blocks = [data[a:b] for a, b in zip(starts, [*starts[1:], len(data)])]
    i, j = choose.below(len(blocks)), choose.below(len(blocks))
    op = choose.pick(("delete", "duplicate", "swap", "rename", "scalar", "field", "field"))
    if op == "delete":
        del blocks[i]
    elif op == "duplicate":
        blocks.insert(j, blocks[i])
    elif op == "swap":
        blocks[i], blocks[j] = blocks[j], blocks[i]
    elif op == "rename":
        key_i, key_j = (b.split(b":", 1)[0] for b in (blocks[i], blocks[j]))
        blocks[i] = key_j + blocks[i][len(key_i):]
    elif op == "scalar":
        blocks[i] = blocks[i].split(b":", 1)[0] + b": " + choose.pick(BAD_VALUES).encode() + b"\n"
    else:
        fields = list(_MATRIX_FIELD_RE.finditer(blocks[i]))
        if fields:
            m = choose.pick(fields)
            value = choose.pick(_MATRIX_VALUES).encode()
            blocks[i] = b"".join((blocks[i][:m.start()], m.group(1), m.group(2), b": ", value, blocks[i][m.end():]))
    return head + b"".join(blocks)


# ---------------------------------------------------------------- JSON (arm config) and JSON lines (episode log)


class _Pairs(list):
    """A JSON object as its (key, value) pairs, so a mutation can duplicate a key."""


class _Raw(str):
    """JSON text written as it is (a bad value that json.dumps cannot make)."""


_LITERALS = {True: "true", False: "false", None: "null"}
_encode_str = json.encoder.encode_basestring_ascii


def _dump(value) -> str:
    """JSON text of a parsed document (json.dumps per leaf is the slow part of a mutation)."""
    if isinstance(value, _Raw):
        return str(value)
    if isinstance(value, str):
        return _encode_str(value)
    if isinstance(value, _Pairs):
        return "{" + ", ".join(f"{_encode_str(k)}: {_dump(v)}" for k, v in value) + "}"
    if isinstance(value, list):
        return "[" + ", ".join([_dump(v) for v in value]) + "]"
    if value is None or isinstance(value, bool):
        return _LITERALS[value]
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")
    return repr(value)


def _containers(value, out: list) -> list:
    if isinstance(value, list):
        out.append(value)
        for item in value:
            _containers(item[1] if isinstance(value, _Pairs) else item, out)
    return out


def json_mutation(choose: Choices, data: bytes) -> bytes:
    """In one object or array of the JSON: an item deleted, duplicated, swapped, wrapped or its value replaced."""
    try:
        doc = json.loads(data, object_pairs_hook=_Pairs)
    except (ValueError, RecursionError):
        return data
    containers = _containers(doc, [])
    if not containers:
        return data
    box = choose.pick(containers)
    if not box:
        box.append(("bogus", 1) if isinstance(box, _Pairs) else 1)
    i, j = choose.below(len(box)), choose.below(len(box))
    op = choose.pick(("delete", "duplicate", "swap", "swap_keys", "wrap", "value", "value"))
    if op == "delete":
        del box[i]
    elif op == "duplicate":
        box.insert(j, box[i])
    elif op == "swap":
        box[i], box[j] = box[j], box[i]
    elif op == "swap_keys" and isinstance(box, _Pairs):
        (ki, vi), (kj, vj) = box[i], box[j]
        box[i], box[j] = (ki, vj), (kj, vi)
    else:
        old = box[i][1] if isinstance(box, _Pairs) else box[i]
        new = [old] if op == "wrap" else _Raw(choose.pick(BAD_VALUES) or '""')
        box[i] = (box[i][0], new) if isinstance(box, _Pairs) else new
    return _dump(doc).encode()


_TYPE_RE = re.compile(rb'"type":\s*"[^"]*"')


def jsonl_mutation(choose: Choices, data: bytes) -> bytes:
    """One line deleted, duplicated, swapped with another, its record type changed, or a JSON mutation in it."""
    lines = data.split(b"\n")
    i, j = choose.below(len(lines)), choose.below(len(lines))
    op = choose.pick(("delete", "duplicate", "swap", "type", "record", "record"))
    if op == "delete":
        del lines[i]
    elif op == "duplicate":
        lines.insert(j, lines[i])
    elif op == "swap":
        lines[i], lines[j] = lines[j], lines[i]
    elif op == "type":
        kind = choose.pick(("start", "step", "end", "resume", "", "1"))
        lines[i] = _TYPE_RE.sub(f'"type":"{kind}"'.encode(), lines[i], count=1)
    else:
        lines[i] = json_mutation(choose, lines[i])
    return b"\n".join(lines)
