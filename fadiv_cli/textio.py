"""Reading user text files (pose files, trajectories, configurations) safely, with one clear error each.

- `read_text`: bounded size; UTF-8 with or without a byte-order mark, UTF-16 with a BOM; a
  permission problem, a folder, binary data or another encoding (latin-1) each named as such.
- `parse_json`: JSON with the failures Python's parser raises besides JSONDecodeError (numbers of
  thousands of digits, nesting too deep) turned into the same one-line error.
- `parse_yaml`: a safe loader (no Python tags) that reads `1e-300` as a number (YAML 1.1 wants a
  dot, `1.0e-300`), refuses documents with more than a few anchors/aliases (an alias bomb
  expands without bound), and reports errors on one line.
- `shorten`: a bounded repr of a user value for messages.

Every function takes `what` (e.g. "trajectory file") and the FadivError subclass to raise, so each
loader keeps its own wording.
"""

from __future__ import annotations

import codecs
import json
import os
import re
from pathlib import Path
from typing import Any

from fadiv_cli.errors import FadivError

MAX_TEXT_BYTES = 256 << 20  # a COLMAP images.txt of 100k views is ~60 MB
MAX_YAML_BYTES = 16 << 20
MAX_YAML_ALIASES = 64
MAX_YAML_DEPTH = 64


def shorten(value: Any, limit: int = 80) -> str:
    """repr(value) cut to `limit` characters (with ...), never expanding a huge value in full."""
    try:
        if isinstance(value, (list, tuple, dict, set)) and len(value) > limit:
            text = f"{type(value).__name__} of {len(value)} items"
        elif isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 256:
            return f"an integer of about {int(value.bit_length() * 0.30103)} digits"
        elif isinstance(value, str) and len(value) > limit * 4:
            text = repr(value[: limit * 2])
        else:
            text = reprlib_repr(value)
    except Exception:
        text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def clip(text: str, limit: int = 160) -> str:
    """A message fragment cut to `limit` characters (with ...)."""
    text = str(text)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def reprlib_repr(value: Any) -> str:
    import reprlib

    r = reprlib.Repr()
    r.maxlist = r.maxtuple = r.maxdict = r.maxset = 8
    r.maxstring = r.maxother = 120
    r.maxlevel = 3
    r.maxlong = 60
    return r.repr(value)


def read_bytes(path: str | Path, what: str = "file", error: type[FadivError] = FadivError,
               limit: int = MAX_TEXT_BYTES, *, advice: dict[str, str] | None = None) -> bytes:
    """A file's bytes, or `error` saying it is missing, a folder, unreadable or too large.

    `advice` replaces the text after the cause for any of the keys "folder", "missing",
    "permission", "os" and "large" (what the user should do, in the caller's words).
    """
    path = Path(path)
    say = {"folder": "is a folder, not a file: give the file itself",
           "missing": "does not exist: check the path",
           "permission": "cannot be read: permission denied: make it readable (chmod a+r)",
           "os": "",
           "large": f"is larger than {limit >> 20} MiB: this is not a {what} fadiv can read"}
    say.update(advice or {})
    try:
        if path.is_dir():
            raise error(f"{what} {path} {say['folder']}")
        kind = special_kind(path)
        if kind is not None:
            raise error(f"{what} {path} is {kind}, not a regular file: give the path of the file itself")
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size > limit:
                raise error(f"{what} {path} {say['large']}")
            data = _read_at_most(f, limit + 1, size)  # what the file holds, never a buffer of the limit's size
    except FileNotFoundError:
        raise error(f"{what} {path} {say['missing']}") from None
    except PermissionError:
        raise error(f"{what} {path} {say['permission']}") from None
    except IsADirectoryError:
        raise error(f"{what} {path} {say['folder']}") from None
    except OSError as e:
        tail = f": {say['os']}" if say["os"] else ""
        raise error(f"{what} {path} cannot be read ({e.strerror or type(e).__name__}){tail}") from None
    if len(data) > limit:
        raise error(f"{what} {path} {say['large']}")
    return data


def special_kind(path: Path) -> str | None:
    """"a FIFO", "a device", "a socket" for such a path (reading one would block or never end), else None."""
    import stat

    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None  # open() says what is wrong
    for test, kind in ((stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a device"), (stat.S_ISBLK, "a device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return kind
    return None


def _read_at_most(f, n: int, size: int = 0) -> bytes:
    """Up to `n` bytes of `f`: its `size` (+1, to see it grew) at once, then pieces of at most 1 MiB
    (a file that grew, or whose size the system does not know, such as /proc's)."""
    parts, total = [], 0
    while total < n:
        part = f.read(min(max(size + 1, 1 << 20) if not parts else 1 << 20, n - total))
        if not part:
            break
        parts.append(part)
        total += len(part)
    return b"".join(parts)


def decode_text(data: bytes, path: str | Path, what: str = "file", error: type[FadivError] = FadivError,
                expect: str = "a text file") -> str:
    """UTF-8 (BOM optional) or BOM-marked UTF-16/32 bytes as str; `error` naming the encoding otherwise."""
    for bom, enc in ((codecs.BOM_UTF32_LE, "utf-32"), (codecs.BOM_UTF32_BE, "utf-32"),
                     (codecs.BOM_UTF8, "utf-8-sig"), (codecs.BOM_UTF16_LE, "utf-16"), (codecs.BOM_UTF16_BE, "utf-16")):
        if data.startswith(bom):
            try:
                return data.decode(enc)
            except UnicodeDecodeError:
                raise error(f"{what} {path} starts with a {enc.upper().replace('-SIG', '')} byte-order mark but is "
                            f"not valid {enc.upper().replace('-SIG', '')}: save it as UTF-8 ({expect})") from None
    if b"\x00" in data[:8192]:
        raise error(f"{what} {path} is not a text file (it holds binary data): give {expect} (UTF-8)")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        raise error(f"{what} {path} is not UTF-8 text (byte 0x{data[e.start]:02x} on line {line}; latin-1 or "
                    f"another encoding?): save it as UTF-8 ({expect})") from None


def read_text(path: str | Path, what: str = "file", error: type[FadivError] = FadivError,
              expect: str = "a text file", limit: int = MAX_TEXT_BYTES) -> str:
    """`read_bytes` then `decode_text`."""
    return decode_text(read_bytes(path, what, error, limit), path, what, error, expect)


class _Duplicate(Exception):
    """A mapping key given twice (args: the key, and for YAML the two line numbers)."""


def _unique_keys(pairs: list) -> dict:
    d = {}
    for k, v in pairs:
        if k in d:
            raise _Duplicate(k)
        d[k] = v
    return d


def parse_json(text: str, path: str | Path, what: str = "file", error: type[FadivError] = FadivError,
               fix: str = "fix the file") -> Any:
    """json.loads with every parser failure as one `error` line (position, reason, `fix`)."""
    try:
        return json.loads(text, object_pairs_hook=_unique_keys)
    except _Duplicate as e:
        raise error(f"{what} {path} gives the key {shorten(e.args[0], 60)} twice in one object (JSON keeps only the "
                    f"last): keep one: {fix}") from None
    except json.JSONDecodeError as e:
        raise error(f"{what} {path} is not valid JSON (line {e.lineno}, column {e.colno}: {e.msg}): {fix}") from None
    except RecursionError:
        raise error(f"{what} {path} is not usable JSON (lists or objects nested too deeply): {fix}") from None
    except ValueError as e:  # e.g. an integer of more than 4300 digits
        reason = str(e).split(";")[0][:120]
        raise error(f"{what} {path} is not usable JSON ({reason}): {fix}") from None


# ------------------------------------------------------------------------------------------ YAML

_FLOAT_RE = re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?(?:[eE][-+]?[0-9]+)?
    |[-+]?\.[0-9][0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""", re.X)


def _safe_loader():
    import yaml

    class Loader(yaml.SafeLoader):
        """SafeLoader that counts anchors/aliases and depth, and reads 1e-300 as a float."""

        def __init__(self, stream):
            super().__init__(stream)
            self._aliases = 0

        def compose_node(self, parent, index):
            if self.check_event(yaml.AliasEvent) or getattr(self.peek_event(), "anchor", None):
                self._aliases += 1
                if self._aliases > MAX_YAML_ALIASES:
                    raise _Refused(f"more than {MAX_YAML_ALIASES} anchors or aliases (&name / *name)")
            self._depth = getattr(self, "_depth", 0) + 1
            try:
                if self._depth > MAX_YAML_DEPTH:
                    raise _Refused(f"lists or mappings nested more than {MAX_YAML_DEPTH} deep")
                return super().compose_node(parent, index)
            finally:
                self._depth -= 1

        def construct_mapping(self, node, deep=False):
            if isinstance(node, yaml.MappingNode):
                seen = {}
                for key_node, _ in node.value:
                    if key_node.tag == "tag:yaml.org,2002:merge":
                        continue
                    key = self.construct_object(key_node, deep=True)
                    line = key_node.start_mark.line + 1
                    try:
                        if key in seen:
                            raise _Duplicate(key, seen[key], line)
                        seen[key] = line
                    except TypeError:  # an unhashable key: the constructor says what is wrong with it
                        continue
            return super().construct_mapping(node, deep)

    # YAML 1.1 resolves `1e-300` (no dot) to a string; accept every plain number form as a float.
    # Integers keep the int resolver (it is tried first for its own forms).
    Loader.yaml_implicit_resolvers = {k: list(v) for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
    Loader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_RE, list("-+0123456789."))
    return Loader


class _Refused(Exception):
    pass


_LOADER = None


def parse_yaml(text: str, path: str | Path, what: str = "file", error: type[FadivError] = FadivError,
               fix: str = "fix the file", limit: int = MAX_YAML_BYTES) -> Any:
    """yaml.safe_load with bounded size and aliases; every failure as one `error` line."""
    import yaml

    global _LOADER
    if _LOADER is None:
        _LOADER = _safe_loader()
    if len(text) > limit:
        raise error(f"{what} {path} is larger than {limit >> 20} MiB of YAML: {fix}")
    loader = None
    try:
        loader = _LOADER(text)
        return loader.get_single_data()
    except _Refused as e:
        raise error(f"{what} {path} is refused as YAML ({e}): {fix}") from None
    except _Duplicate as e:
        key, first, again = e.args
        raise error(f"{what} {path} gives the key {shorten(key, 60)} twice (lines {first} and {again}; YAML keeps only "
                    f"the last): keep one: {fix}") from None
    except yaml.constructor.ConstructorError as e:
        problem = " ".join(str(getattr(e, "problem", None) or "cannot be read").split())
        mark = getattr(e, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        if "could not determine a constructor for the tag" in problem:
            tag = problem.split("tag", 1)[1].strip().strip("'")
            problem = f"tag {clip(tag, 60)} is not allowed (plain YAML only: no Python objects)"
        raise error(f"{what} {path} is not valid YAML ({clip(problem, 160)}{at}): {fix}") from None
    except yaml.YAMLError as e:
        problem = " ".join(str(getattr(e, "problem", None) or e).split())
        mark = getattr(e, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise error(f"{what} {path} is not valid YAML ({clip(problem, 160)}{at}): {fix}") from None
    except RecursionError:
        raise error(f"{what} {path} is refused as YAML (nested too deeply): {fix}") from None
    except ValueError as e:  # e.g. an integer of more than 4300 digits
        raise error(f"{what} {path} is not usable YAML ({str(e).split(';')[0][:120]}): {fix}") from None
    finally:
        if loader is not None:
            loader.dispose()


def parse_list(spec: str | None) -> list[str]:
    """'A,B, C' -> ['A', 'B', 'C'] (empty entries dropped): the comma lists of the options."""
    return [s.strip() for s in (spec or "").split(",") if s.strip()]
