"""Regenerate groundstation/sim/firmware_toc.py: the log and parameter names of a firmware build.

    python tools/firmware_toc.py /path/to/crazyflie-firmware [--ref 2026.08] [--platform CF2]

Reads (never copies) a crazyflie-firmware checkout: evaluates its Kconfig defaults for the
platform (a default ``cf2_defconfig`` build), follows the Kbuild files to the compiled C
sources, honours ``#if``/``#ifdef CONFIG_...`` blocks in them and collects every
``LOG_GROUP_START``/``LOG_ADD*`` and ``PARAM_GROUP_START``/``PARAM_ADD*``: group, name, type and
flags (core, read-only, persistent). Deck drivers are compiled into a default build, so their
names are in the TOC of a Crazyflie that has no deck, as on the real one. The output is the
interface only (names and types), which is what cflib scripts see. Kconfig is evaluated with a
small approximation (first default, ``depends on`` with ``&&``/``||``/``!``, ``select``,
choice defaults); this is enough for the default build and is checked by tests against names a
deck-less drone is known to have.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from pathlib import Path

LOG_TYPES = {
    "LOG_UINT8": 1,
    "LOG_UINT16": 2,
    "LOG_UINT32": 3,
    "LOG_INT8": 4,
    "LOG_INT16": 5,
    "LOG_INT32": 6,
    "LOG_FLOAT": 7,
    "LOG_FP16": 8,
}
PARAM_TYPES = {
    "PARAM_UINT8": 0x08,
    "PARAM_INT8": 0x00,
    "PARAM_UINT16": 0x09,
    "PARAM_INT16": 0x01,
    "PARAM_UINT32": 0x0A,
    "PARAM_INT32": 0x02,
    "PARAM_FLOAT": 0x06,
}
PARAM_FLAGS = {"PARAM_RONLY": 0x40, "PARAM_PERSISTENT": 0x100, "PARAM_CORE": 0x20}


class Repo:
    def __init__(self, path: Path, ref: str | None):
        self.path, self.ref = path, ref

    def read(self, rel: str) -> str | None:
        if self.ref is None:
            f = self.path / rel
            return f.read_text(errors="replace") if f.is_file() else None
        r = subprocess.run(
            ["git", "-C", str(self.path), "show", f"{self.ref}:{rel}"],
            capture_output=True,
            text=True,
            errors="replace",
            check=False,
        )
        return r.stdout if r.returncode == 0 else None

    def ls(self, pattern: str) -> list[str]:
        if self.ref is None:
            return [str(p.relative_to(self.path)) for p in self.path.rglob(pattern)]
        r = subprocess.run(
            ["git", "-C", str(self.path), "ls-tree", "-r", "--name-only", self.ref],
            capture_output=True,
            text=True,
            check=False,
        )
        return [n for n in r.stdout.splitlines() if Path(n).match(pattern)]


# ---- Kconfig ------------------------------------------------------------------------------


def eval_expr(expr: str, cfg: dict[str, str]) -> bool:
    expr = expr.strip()
    tokens = re.findall(r"\|\||&&|!|\(|\)|[A-Za-z0-9_]+|=|\"[^\"]*\"", expr)
    pos = 0

    def atom() -> bool:
        nonlocal pos
        tok = tokens[pos]
        pos += 1
        if tok == "!":
            return not atom()
        if tok == "(":
            v = orx()
            pos += 1  # ')'
            return v
        if pos < len(tokens) and tokens[pos] == "=":
            pos += 1
            rhs = tokens[pos].strip('"')
            pos += 1
            return cfg.get(tok, "n") == rhs
        if tok == "y":
            return True
        if tok == "n":
            return False
        return cfg.get(tok, "n") not in ("n", "")

    def andx() -> bool:
        nonlocal pos
        v = atom()
        while pos < len(tokens) and tokens[pos] == "&&":
            pos += 1
            v = atom() and v
        return v

    def orx() -> bool:
        nonlocal pos
        v = andx()
        while pos < len(tokens) and tokens[pos] == "||":
            pos += 1
            v = andx() or v
        return v

    try:
        return orx()
    except IndexError:
        return True


def kconfig(repo: Repo, platform: str) -> dict[str, str]:
    entries: list[dict] = []
    choices: list[tuple[str | None, list[str], list[str]]] = []
    for rel in ["Kconfig", *sorted(repo.ls("Kconfig")), *sorted(repo.ls("*/Kconfig"))]:
        text = repo.read(rel)
        if text is None:
            continue
        cur: dict | None = None
        menu_stack: list[list[str]] = [[]]
        menu_deps: list[str] = []
        in_choice: tuple[str | None, list[str], list[str]] | None = None
        for raw in text.splitlines():
            line = raw.strip()
            m = re.match(r"(menu)?config\s+(\w+)", line)
            if m:
                cur = {"name": m.group(2), "defaults": [], "deps": list(menu_deps), "sel": []}
                cur["type"] = "bool"
                entries.append(cur)
                if in_choice is not None:
                    in_choice[1].append(cur["name"])
                continue
            if line.startswith("choice"):
                in_choice = (None, [], list(menu_deps))
                cur = None
                continue
            if line.startswith("endchoice"):
                if in_choice is not None:
                    choices.append(in_choice)
                in_choice = None
                continue
            if line.startswith(("menu ", "if ")):
                menu_stack.append([line[3:]] if line.startswith("if ") else [])
                menu_deps = [d for level in menu_stack for d in level]
                cur = None
                continue
            if line.startswith(("endmenu", "endif")):
                if len(menu_stack) > 1:
                    menu_stack.pop()
                menu_deps = [d for level in menu_stack for d in level]
                cur = None
                continue
            if cur is None:
                if in_choice is not None and line.startswith("default "):
                    in_choice = (line.split()[1], in_choice[1], in_choice[2])
                elif line.startswith("depends on") and in_choice is None:
                    menu_stack[-1].append(line[len("depends on") :])
                    menu_deps = [d for level in menu_stack for d in level]
                continue
            if re.match(r"(bool|tristate)\b", line):
                cur["type"] = "bool"
            elif re.match(r"(int|hex)\b", line):
                cur["type"] = "int"
            elif line.startswith("string"):
                cur["type"] = "string"
            elif line.startswith("default "):
                rest = line[len("default ") :]
                val, _, cond = rest.partition(" if ")
                cur["defaults"].append((val.strip(), cond.strip() or None))
            elif line.startswith("depends on"):
                cur["deps"].append(line[len("depends on") :])
            elif line.startswith("select "):
                parts = line.split()
                cur["sel"].append((parts[1], " ".join(parts[3:]) if "if" in parts else None))
    cfg: dict[str, str] = {f"PLATFORM_{platform}": "y"}
    for _ in range(6):  # fixed point over defaults, dependencies and selects
        for e in entries:
            if e["name"].startswith("PLATFORM_"):
                continue
            if not all(eval_expr(d, cfg) for d in e["deps"]):
                cfg[e["name"]] = "n" if e["type"] == "bool" else ""
                continue
            value = "n" if e["type"] == "bool" else ""
            for val, cond in e["defaults"]:
                if cond is None or eval_expr(cond, cfg):
                    value = val.strip('"')
                    if e["type"] == "bool":
                        value = "y" if eval_expr(val, cfg) else "n"
                    break
            if cfg.get(e["name"]) == "y" and e["type"] == "bool" and value == "n":
                continue  # selected by another entry
            cfg[e["name"]] = value
        for e in entries:
            if cfg.get(e["name"]) == "y":
                for name, cond in e["sel"]:
                    if cond is None or eval_expr(cond, cfg):
                        cfg[name] = "y"
        for default, members, deps in choices:
            if not all(eval_expr(d, cfg) for d in deps):
                continue
            chosen = [m for m in members if cfg.get(m) == "y"]
            if len(chosen) != 1:
                pick = default or (members[0] if members else None)
                for m in members:
                    cfg[m] = "y" if m == pick else "n"
    return cfg


# ---- Kbuild -------------------------------------------------------------------------------


def compiled_sources(repo: Repo, cfg: dict[str, str]) -> list[str]:
    out: list[str] = []

    def walk(folder: str) -> None:
        text = repo.read(f"{folder}/Kbuild")
        if text is None:
            return
        for line in text.splitlines():
            m = re.match(r"\s*obj-(y|\$\(CONFIG_(\w+)\))\s*\+=\s*(.+)", line)
            if not m:
                continue
            if m.group(2) and cfg.get(m.group(2), "n") != "y":
                continue
            for item in m.group(3).split():
                if item.endswith("/"):
                    walk(f"{folder}/{item.rstrip('/')}")
                elif item.endswith(".o"):
                    out.append(f"{folder}/{item[:-2]}.c")

    walk("src")
    return out


# ---- the C files --------------------------------------------------------------------------


def preprocess(text: str, cfg: dict[str, str]) -> str:
    """Keep the lines an #if/#ifdef on CONFIG_ symbols would keep (unknown conditions: kept)."""

    def defined(name: str) -> bool:
        return name.startswith("CONFIG_") and cfg.get(name[7:], "n") not in ("n", "")

    def cond(expr: str) -> bool:
        expr = re.sub(r"//.*|/\*.*?\*/", "", expr).strip()
        e = re.sub(
            r"defined\s*\(\s*(\w+)\s*\)", lambda m: "1" if defined(m.group(1)) else "0", expr
        )
        e = re.sub(r"defined\s+(\w+)", lambda m: "1" if defined(m.group(1)) else "0", e)

        def value(m: re.Match[str]) -> str:
            name = m.group(0)
            if name.startswith("CONFIG_"):
                v = cfg.get(name[7:], "n")
                return "1" if v == "y" else ("0" if v in ("n", "") else v)
            return name

        e = re.sub(r"\b[A-Za-z_]\w*\b", value, e)
        e = e.replace("&&", " and ").replace("||", " or ").replace("!", " not ")
        e = e.replace(" not =", "!=")
        try:
            return bool(eval(e, {}, {}))
        except Exception:  # noqa: BLE001 - an expression we cannot evaluate is kept
            return True

    keep: list[bool] = []
    taken: list[bool] = []
    lines = []
    for line in text.splitlines():
        s = line.strip()
        m = re.match(r"#\s*(ifdef|ifndef|if|elif|else|endif)\b(.*)", s)
        if m:
            kind, rest = m.group(1), m.group(2).strip()
            parent = all(keep)
            if kind in ("ifdef", "ifndef", "if"):
                if kind == "ifdef":
                    c = defined(rest.split()[0]) if rest.startswith("CONFIG_") else True
                elif kind == "ifndef":
                    c = not defined(rest.split()[0]) if rest.startswith("CONFIG_") else True
                else:
                    c = cond(rest)
                keep.append(c)
                taken.append(c)
            elif kind == "elif" and keep:
                c = (not taken[-1]) and cond(rest)
                keep[-1] = c
                taken[-1] = taken[-1] or c
            elif kind == "else" and keep:
                keep[-1] = not taken[-1]
            elif kind == "endif" and keep:
                keep.pop()
                taken.pop()
            _ = parent
            continue
        if all(keep):
            lines.append(line)
    return "\n".join(lines)


def strip_comments(text: str) -> str:
    text = re.sub(r"/\*.*?\*/", " ", text, flags=re.DOTALL)
    return re.sub(r"//[^\n]*", "", text)


NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


def _initial_value(text: str, address: list[str]) -> float | None:
    """The literal a parameter's variable is initialised with in its file, if it has one."""
    if not address:
        return None
    m = re.fullmatch(r"&\s*(\w+)", address[0].strip())
    if not m:
        return None
    init = re.search(  # a declaration with an initialiser, not a later assignment
        rf"^\s*(?:static\s+)?(?:volatile\s+)?(?:const\s+)?\w+\s+{m.group(1)}\s*=\s*"
        rf"({NUMBER}|0x[0-9A-Fa-f]+|true|false)[fFuUlL]*\s*[;,]",
        text,
        flags=re.MULTILINE,
    )
    if not init:
        return None
    v = init.group(1)
    if v in ("true", "false"):
        return 1.0 if v == "true" else 0.0
    return float(int(v, 16)) if v.lower().startswith("0x") else float(v)


def extract(text: str, cfg: dict[str, str]):
    logs, params = [], []
    group_kind, group = None, None
    debug_logs = cfg.get("DEBUG_LOG_ENABLE", "n") == "y"
    pat = re.compile(
        r"\b(LOG_GROUP_START|LOG_GROUP_STOP|PARAM_GROUP_START|PARAM_GROUP_STOP|"
        r"LOG_ADD_DEBUG|LOG_ADD_CORE|LOG_ADD_BY_FUNCTION|LOG_ADD|"
        r"PARAM_ADD_CORE_WITH_CALLBACK|PARAM_ADD_WITH_CALLBACK|PARAM_ADD_CORE|PARAM_ADD_FULL|"
        r"PARAM_ADD)\s*\(([^;{}]*?)\)\s*(?=[\n;A-Z}]|$)"
    )
    for m in pat.finditer(text):
        macro, args = m.group(1), [a.strip() for a in m.group(2).split(",")]
        if macro.endswith("GROUP_START"):
            group_kind, group = macro.split("_")[0], args[0]
            continue
        if macro.endswith("GROUP_STOP"):
            group_kind, group = None, None
            continue
        if group is None or len(args) < 2:
            continue
        type_expr, name = args[0], args[1]
        if macro.startswith("LOG") and group_kind == "LOG":
            if macro == "LOG_ADD_DEBUG" and not debug_logs:
                continue
            base = next(
                (v for k, v in LOG_TYPES.items() if re.search(rf"\b{k}\b", type_expr)), None
            )
            if base is not None:
                logs.append((group, name, base, macro == "LOG_ADD_CORE"))
        elif macro.startswith("PARAM") and group_kind == "PARAM":
            base = next(
                (v for k, v in PARAM_TYPES.items() if re.search(rf"\b{k}\b", type_expr)), None
            )
            if base is None:
                continue
            flags = 0
            for k, v in PARAM_FLAGS.items():
                if re.search(rf"\b{k}\b", type_expr):
                    flags |= v
            if "CORE" in macro:
                flags |= PARAM_FLAGS["PARAM_CORE"]
            params.append((group, name, base, flags, _initial_value(text, args[2:3])))
    return logs, params


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("firmware", type=Path)
    ap.add_argument("--ref", default=None, help="git ref (tag) to read; default the work tree")
    ap.add_argument("--platform", default="CF2")
    ap.add_argument("--out", type=Path, default=Path("groundstation/sim/firmware_toc.py"))
    args = ap.parse_args(argv)
    repo = Repo(args.firmware, args.ref)
    cfg = kconfig(repo, args.platform)
    sources = compiled_sources(repo, cfg)
    logs, params, seen_l, seen_p = [], [], set(), set()
    for rel in sources:
        text = repo.read(rel)
        if text is None:  # generated at build time from a template (version.vtpl)
            text = repo.read(rel[:-2] + ".vtpl")
        if text is None:
            continue
        lg, pr = extract(strip_comments(preprocess(text, cfg)), cfg)
        for g, n, t, core in lg:
            if (g, n) not in seen_l:
                seen_l.add((g, n))
                logs.append((g, n, t, core))
        for g, n, t, f, v in pr:
            if (g, n) not in seen_p:
                seen_p.add((g, n))
                params.append((g, n, t, f, v))
    ref = args.ref or "work tree"
    lines = [
        (
            f'"""Log and parameter names of crazyflie-firmware {ref}, platform {args.platform}, '
            "default build."
        ),
        "",
        "Generated by tools/firmware_toc.py from the firmware's Kconfig, Kbuild and sources:",
        "names and types only (the interface cflib sees). Do not edit by hand.",
        '"""',
        "",
        f"FIRMWARE_REF = {ref!r}",
        "",
        "#: (group, name, log type id, core)",
        "LOG: tuple[tuple[str, str, int, bool], ...] = (",
        *(f"    ({g!r}, {n!r}, {t}, {c}),".replace("'", '"') for g, n, t, c in logs),
        ")",
        "",
        "#: (group, name, param type id, flags: 0x20 core, 0x40 read-only, 0x100 persistent,",
        "#: the literal its variable starts with in the source, or None)",
        "PARAM: tuple[tuple[str, str, int, int, float | None], ...] = (",
        *(
            f"    ({g!r}, {n!r}, 0x{t:02X}, 0x{f:03X}, {v!r}),".replace("'", '"')
            for g, n, t, f, v in params
        ),
        ")",
        "",
    ]
    args.out.write_text("\n".join(lines))
    print(
        f"{len(sources)} sources, {len(logs)} log variables, {len(params)} parameters -> {args.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
