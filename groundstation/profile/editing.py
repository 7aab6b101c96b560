"""Editing a profile file in place: set one table, keep every comment and line of the rest.

Editing the text keeps the file's comments and layout, which a parse-and-dump would lose; the
result is checked to parse to exactly the intended data (else a clean dump is written) and is
validated with the profile loader before it replaces the file, so a failure leaves the original
untouched.
"""

from __future__ import annotations

import os
import re
import tempfile
import tomllib
from pathlib import Path
from typing import Any

import tomli_w

from groundstation.profile.loading import load_profile


def _edited_text(text: str, table: tuple[str, ...], values: dict[str, float]) -> str:
    """The TOML text with its ``[a.b]`` table replaced (or appended)."""
    body = "".join(f"{k} = {float(v)!r}\n" for k, v in values.items())
    name = ".".join(table)
    lines = text.splitlines(keepends=True)
    header = re.compile(r"^\s*\[\s*" + r"\s*\.\s*".join(map(re.escape, table)) + r"\s*\]\s*(#.*)?$")
    start = next((i for i, ln in enumerate(lines) if header.match(ln.rstrip("\r\n"))), None)
    if start is None:
        sep = "" if not text or text.endswith("\n") else "\n"
        return f"{text}{sep}\n[{name}]\n{body}"
    end = start + 1
    while end < len(lines) and not lines[end].lstrip().startswith("["):
        end += 1
    # Keep trailing blank/comment lines that belong before the next table.
    keep_from = end
    while keep_from > start + 1 and (
        not lines[keep_from - 1].strip() or lines[keep_from - 1].lstrip().startswith("#")
    ):
        keep_from -= 1
    return "".join(lines[: start + 1]) + body + "".join(lines[keep_from:])


def write_table(path: Path, table: str, values: dict[str, float]) -> None:
    """Set the dotted ``table`` (e.g. ``estimation.weights``) in the profile at ``path`` to
    ``values``; create the file if missing. Raises ProfileError (the file is left as it was)
    when the result does not validate, ValueError when a parent key is not a table."""
    parts = tuple(table.split("."))
    text = path.read_text(encoding="utf-8") if path.exists() else ""
    data: dict[str, Any] = tomllib.loads(text) if text else {"name": path.stem}
    node = data
    for i, part in enumerate(parts[:-1]):
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            bad = ".".join(parts[: i + 1])
            raise ValueError(f"{path}: {bad!r} is not a table")  # noqa: TRY004 - a bad file
        node = child
    node[parts[-1]] = {k: float(v) for k, v in values.items()}
    new_text = _edited_text(text, parts, values) if text else tomli_w.dumps(data)
    try:
        same = tomllib.loads(new_text) == data
    except tomllib.TOMLDecodeError:
        same = False
    if not same:  # an unusual layout (e.g. inline tables): fall back to a clean dump
        new_text = tomli_w.dumps(data)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".toml", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(new_text)
        load_profile(tmp)  # raises ProfileError naming the key if the result is unusable
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
