"""YAML files a user hands us (parameter files, scenario files), read within limits.

:func:`load_yaml` reads at most ``limits.max_bytes`` bytes, refuses what is not UTF-8 YAML
text (naming the format of a bag or database passed by mistake), and parses with a safe loader
that refuses, before anything is expanded:

- nesting deeper than ``limits.max_depth`` collections (the composer recurses per level: a
  deep file would end in a RecursionError);
- more than ``limits.max_nodes`` nodes once every alias is expanded (an "alias bomb": a few
  hundred bytes of nested aliases stand for billions of nodes, which any code walking the
  result, or printing a value of it, would take minutes and gigabytes for);
- an alias inside the node it names (a recursive structure, which no parameter or scenario is);
- a key given twice in one mapping (YAML forbids it; PyYAML would keep the last silently and
  drop a whole section of a parameter file).

Every refusal is one :class:`~scanfusion_cli.errors.ScanfusionError` (of the caller's class)
whose text starts with the file's name and says the line; values quoted in messages are cut
by :func:`short` so that no message is long.
"""

from __future__ import annotations

import reprlib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from scanfusion_cli.errors import ScanfusionError

if TYPE_CHECKING:
    from importlib.resources.abc import Traversable


@dataclass(frozen=True, slots=True)
class Limits:
    """What a YAML file may hold (see the module docstring)."""

    max_bytes: int
    max_depth: int = 64
    max_nodes: int = 100_000


#: Leading bytes of the files that are passed where YAML is expected by mistake.
_MAGIC: tuple[tuple[bytes, str], ...] = (
    (b"\x89MCAP", "an MCAP file"),
    (b"#ROSBAG", "a ROS 1 bag"),
    (b"SQLite format 3\x00", "an SQLite database (a rosbag2 .db3?)"),
    (b"\xd4\xc3\xb2\xa1", "a pcap capture"),
    (b"\xa1\xb2\xc3\xd4", "a pcap capture"),
    (b"\x0a\x0d\x0d\x0a", "a pcapng capture"),
    (b"\x89PNG", "a PNG image"),
    (b"PK\x03\x04", "a zip archive"),
    (b"\x1f\x8b", "a gzip file"),
)

_short = reprlib.Repr()
_short.maxstring = 40
_short.maxother = 40
_short.maxlist = 4
_short.maxdict = 4
_short.maxlevel = 2


def short(value: Any) -> str:
    """repr(value), cut to a few dozen characters (for error messages)."""
    return _short.repr(value)


class _Refused(Exception):
    """Internal: the loader refuses the document (message without the file name)."""


def _line(mark: Any) -> str:
    return f"line {mark.line + 1}" if mark is not None else "somewhere"


def _make_loader() -> type:
    import yaml
    from yaml.events import AliasEvent, MappingStartEvent, ScalarEvent, SequenceStartEvent
    from yaml.nodes import MappingNode

    class Loader(yaml.SafeLoader):
        limits = Limits(max_bytes=0)

        def __init__(self, stream: str) -> None:
            super().__init__(stream)
            self._depth = 0
            self._total = 0  # nodes composed so far, aliases counted expanded
            self._open: set[str] = set()  # anchors whose node is being composed
            self._sizes: dict[str, int] = {}  # anchor -> expanded size of its node

        def _count(self, n: int, mark: Any) -> None:
            self._total += n
            if self._total > self.limits.max_nodes:
                raise _Refused(f"{_line(mark)}: more than {self.limits.max_nodes:,} values "
                               f"once its aliases are expanded (an alias bomb?)")

        def compose_node(self, parent: Any, index: Any) -> Any:
            event = self.peek_event()
            if self.check_event(AliasEvent):
                anchor = event.anchor
                if anchor in self._open:
                    raise _Refused(f"{_line(event.start_mark)}: the alias *{anchor} lies inside "
                                   f"the node it names (a recursive alias)")
                self._count(self._sizes.get(anchor, 1), event.start_mark)
                return super().compose_node(parent, index)
            if self.check_event(ScalarEvent):
                self._count(1, event.start_mark)
                node = super().compose_node(parent, index)
                if event.anchor is not None:
                    self._sizes[event.anchor] = 1
                return node
            assert isinstance(event, SequenceStartEvent | MappingStartEvent)
            self._depth += 1
            if self._depth > self.limits.max_depth:
                raise _Refused(f"{_line(event.start_mark)}: nested deeper than "
                               f"{self.limits.max_depth} levels")
            before = self._total
            self._count(1, event.start_mark)
            if event.anchor is not None:
                self._open.add(event.anchor)
            node = super().compose_node(parent, index)
            if event.anchor is not None:
                self._open.discard(event.anchor)
                self._sizes[event.anchor] = self._total - before
            self._depth -= 1
            return node

        def construct_mapping(self, node: Any, deep: bool = False) -> Any:
            if isinstance(node, MappingNode):
                seen: dict[Any, int] = {}
                for key_node, _ in node.value:
                    if key_node.tag == "tag:yaml.org,2002:merge":
                        continue
                    key = self.construct_object(key_node, deep=True)
                    try:
                        first = seen.get(key)
                    except TypeError:  # an unhashable key: the base class says so
                        continue
                    if first is not None:
                        raise _Refused(
                            f"{_line(key_node.start_mark)}: the key {short(key)} is given a "
                            f"second time (first at line {first}); YAML keys must be unique "
                            f"in a mapping: merge the two")
                    seen[key] = key_node.start_mark.line + 1
            return super().construct_mapping(node, deep)

    return Loader


_LOADER: type | None = None


def _sniff(data: bytes) -> str | None:
    """What the bytes are when they are plainly not YAML text, else None."""
    for magic, what in _MAGIC:
        if data.startswith(magic):
            return what
    if b"\x00" in data[:4096]:
        return "binary data"
    return None


def read_limited(path: Path | Traversable, max_bytes: int) -> bytes:
    """At most ``max_bytes + 1`` bytes of the file (OSError as the file system gives it)."""
    with path.open("rb") as f:
        data: bytes = f.read(max_bytes + 1)
    return data


def parse_yaml(data: bytes, source: str, limits: Limits, error: type[ScanfusionError]) -> Any:
    """The YAML document in ``data`` (see the module docstring); ``error(f"{source}: ...")``."""
    import yaml

    global _LOADER
    if len(data) > limits.max_bytes:
        raise error(f"{source}: larger than {limits.max_bytes:,} bytes, more than any such file "
                    f"needs (refused: a YAML file that large takes long to read)")
    what = _sniff(data)
    if what is not None:
        raise error(f"{source}: is {what}, not a YAML text file")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise error(f"{source}: not UTF-8 text (byte {err.start} is "
                    f"{data[err.start:err.start + 1]!r}); save it as UTF-8") from None
    if _LOADER is None:
        _LOADER = _make_loader()
    loader = _LOADER(text)
    loader.limits = limits
    try:
        return loader.get_single_data()
    except _Refused as err:
        raise error(f"{source}: {err}") from None
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = " ".join(str(err.problem or err.context or "").split())
        raise error(f"{source}: not valid YAML{where}: {problem[:120]}") from None
    except yaml.YAMLError as err:
        raise error(f"{source}: not valid YAML: {' '.join(str(err).split())[:120]}") from None
    except RecursionError:  # cannot happen within max_depth; a last guard
        raise error(f"{source}: nested too deeply") from None
    finally:
        loader.dispose()


def load_yaml(path: Path | Traversable, source: str, limits: Limits,
              error: type[ScanfusionError]) -> tuple[Any, bytes]:
    """Read and parse a YAML file within ``limits``: (document, the file's bytes).

    OSError of reading is left to the caller (which knows what to say about a missing file).
    """
    data = read_limited(path, limits.max_bytes)
    return parse_yaml(data, source, limits, error), data
