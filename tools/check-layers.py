#!/usr/bin/env python3
"""Fails when a module imports a module above it (or a forbidden peer).

Every `services/*/layers.toml` that exists is checked against the crate's `src/`:

    layers = [["model"], ["store", "fleet"], ["api", "workers"], ["app"]]
    # optional: peers that may import each other
    [[allow_same]]
    modules = ["store", "fleet"]

(an entry of `layers` may also be a table `{ modules = [...], allow_same = true }`).
A module's layer is the layer of its top-level module (the child of lib.rs it lives in).
`use crate::x...` lines (grouped ones too: `use crate::{a, b::c}`) and inline `crate::x::`
paths count; `super::` stays inside a module and is not checked. Modules not named in the
file (lib.rs, main.rs, unlisted helpers) are not checked, but nothing may import `app` if
it is the top layer.

Usage: check-layers.py [ROOT]    check every layers.toml under ROOT (default: the repo)
       check-layers.py --self-test
Exit status 1 on any violation.
"""

from __future__ import annotations

import re
import sys
import tempfile
import tomllib
from dataclasses import dataclass
from pathlib import Path

USE_RE = re.compile(r"\buse\s+crate::")
INLINE_RE = re.compile(r"(?<![\w:])crate::([A-Za-z_][A-Za-z0-9_]*)")


@dataclass
class Layers:
    index: dict[str, int]
    same_ok: dict[str, set[str]]


def load_layers(path: Path) -> Layers:
    data = tomllib.loads(path.read_text())
    index: dict[str, int] = {}
    same_ok: dict[str, set[str]] = {}
    for i, entry in enumerate(data.get("layers", [])):
        if isinstance(entry, dict):
            mods = list(entry.get("modules", []))
            allow = bool(entry.get("allow_same", False))
        else:
            mods, allow = list(entry), False
        for m in mods:
            if m in index:
                raise SystemExit(f"{path}: module {m!r} listed twice")
            index[m] = i
        if allow:
            for m in mods:
                same_ok.setdefault(m, set()).update(x for x in mods if x != m)
    for group in data.get("allow_same", []):
        mods = list(group.get("modules", []))
        for m in mods:
            same_ok.setdefault(m, set()).update(x for x in mods if x != m)
    return Layers(index, same_ok)


def strip_comments(src: str) -> str:
    """Blanks comments and string literals (keeping line breaks) so paths in them do not count."""
    out = []
    i, n = 0, len(src)
    while i < n:
        c = src[i]
        if src.startswith("//", i):
            j = src.find("\n", i)
            j = n if j < 0 else j
            out.append(" " * (j - i))
            i = j
        elif src.startswith("/*", i):
            depth, j = 1, i + 2
            while j < n and depth:
                if src.startswith("/*", j):
                    depth, j = depth + 1, j + 2
                elif src.startswith("*/", j):
                    depth, j = depth - 1, j + 2
                else:
                    j += 1
            out.append("".join("\n" if ch == "\n" else " " for ch in src[i:j]))
            i = j
        elif c == "r" and re.match(r'r#*"', src[i:i + 10]) and (i == 0 or not (src[i - 1].isalnum() or src[i - 1] == "_")):
            m = re.match(r'r(#*)"', src[i:])
            end = src.find('"' + m.group(1), i + len(m.group(0)))
            j = n if end < 0 else end + 1 + len(m.group(1))
            out.append("".join("\n" if ch == "\n" else " " for ch in src[i:j]))
            i = j
        elif c == '"':
            j = i + 1
            while j < n and src[j] != '"':
                j += 2 if src[j] == "\\" else 1
            j = min(j + 1, n)
            out.append("".join("\n" if ch == "\n" else " " for ch in src[i:j]))
            i = j
        elif c == "'" and re.match(r"'(\\.|[^\\'])'", src[i:i + 4]):
            # a char literal such as '"' (lifetimes like 'a are left alone)
            m = re.match(r"'(\\.|[^\\'])'", src[i:])
            out.append(" " * len(m.group(0)))
            i += len(m.group(0))
        else:
            out.append(c)
            i += 1
    return "".join(out)


def use_targets(text: str, start: int) -> list[str]:
    """Top-level module names of the `use crate::...;` starting at `start` (after `crate::`)."""
    end = text.find(";", start)
    body = text[start:end if end >= 0 else len(text)]
    body = re.sub(r"\s+", "", body)
    if body.startswith("{"):
        depth, names, cur = 0, [], ""
        for ch in body[1:]:
            if ch == "{":
                depth += 1
            elif ch == "}":
                if depth == 0:
                    break
                depth -= 1
            elif ch == "," and depth == 0:
                names.append(cur)
                cur = ""
                continue
            if depth == 0 or ch not in "{}":
                cur += ch if depth == 0 else ""
        names.append(cur)
        return [re.split(r"::|\{", x)[0] for x in names if x and x != "self"]
    m = re.match(r"[A-Za-z_][A-Za-z0-9_]*", body)
    return [m.group(0)] if m else []


def imports(src: str) -> list[tuple[int, str]]:
    """(line, top-level module) for every crate path in `src`."""
    text = strip_comments(src)
    found: list[tuple[int, str]] = []
    use_spans: list[tuple[int, int]] = []
    for m in USE_RE.finditer(text):
        start = m.end()
        end = text.find(";", start)
        end = len(text) if end < 0 else end
        use_spans.append((m.start(), end))
        line = text.count("\n", 0, m.start()) + 1
        for name in use_targets(text, start):
            found.append((line, name))
    for m in INLINE_RE.finditer(text):
        if any(a <= m.start() < b for a, b in use_spans):
            continue
        found.append((text.count("\n", 0, m.start()) + 1, m.group(1)))
    return found


def top_module(src_dir: Path, file: Path) -> str | None:
    rel = file.relative_to(src_dir)
    if len(rel.parts) == 1:
        stem = rel.stem
        return None if stem in ("lib", "main") else stem
    return rel.parts[0]


def check_crate(crate: Path) -> list[str]:
    layers = load_layers(crate / "layers.toml")
    src_dir = crate / "src"
    errors = []
    for file in sorted(src_dir.rglob("*.rs")):
        me = top_module(src_dir, file)
        if me is None or me not in layers.index:
            continue
        mine = layers.index[me]
        for line, target in imports(file.read_text()):
            if target == me or target not in layers.index:
                continue
            theirs = layers.index[target]
            where = f"{file}:{line}"
            if theirs > mine:
                errors.append(f"{where}: `{me}` (layer {mine}) imports `{target}` (layer {theirs}, above)")
            elif theirs == mine and target not in layers.same_ok.get(me, set()):
                errors.append(f"{where}: `{me}` imports its peer `{target}` (same layer {mine}, not allowed)")
    return errors


def check_root(root: Path) -> int:
    tomls = sorted(root.glob("services/*/layers.toml"))
    if not tomls:
        print(f"check-layers: no services/*/layers.toml under {root}", file=sys.stderr)
        return 1
    errors = []
    for t in tomls:
        errors += check_crate(t.parent)
    for e in errors:
        print(e)
    names = ", ".join(str(t.parent.relative_to(root)) for t in tomls)
    if errors:
        print(f"check-layers: {len(errors)} layer violation(s) in {names}", file=sys.stderr)
        return 1
    print(f"check-layers: ok ({names})")
    return 0


def self_test() -> int:
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        src = root / "services/demo/src"
        (src / "store").mkdir(parents=True)
        (root / "services/demo/layers.toml").write_text(
            'layers = [["model"], ["store", "fleet"], ["api", "workers"], ["app"]]\n'
        )
        files = {
            "lib.rs": "mod app; mod model; mod store;\n",
            "model.rs": "//! bottom\npub struct A;\n",
            "fleet.rs": "use crate::model::A;\n",
            "store/mod.rs": "use crate::model::A;\n// use crate::app::X;\nconst S: &str = \"crate::api::x\";\n",
            "workers.rs": "use crate::{model, store::{Store, x}};\n",
            "api.rs": "use crate::model;\n",
            "app.rs": "use crate::{api, workers};\n",
        }
        for name, body in files.items():
            (src / name).write_text(body)
        assert check_root(root) == 0, "a clean tree must pass"

        (src / "store/jobs.rs").write_text("use crate::model;\nfn f() { crate::api::run(); }\n")
        errs = check_crate(root / "services/demo")
        assert len(errs) == 1 and "store/jobs.rs:2" in errs[0] and "`api`" in errs[0], errs
        (src / "store/jobs.rs").unlink()

        (src / "model.rs").write_text("use crate::{\n    store::Store,\n};\n")
        errs = check_crate(root / "services/demo")
        assert len(errs) == 1 and "model.rs:1" in errs[0], errs
        assert check_root(root) == 1, "an upward import must fail"
        (src / "model.rs").write_text("pub struct A;\n")

        (src / "api.rs").write_text("use crate::workers::Thing;\n")
        errs = check_crate(root / "services/demo")
        assert len(errs) == 1 and "peer" in errs[0], errs
        (root / "services/demo/layers.toml").write_text(
            'layers = [["model"], ["store", "fleet"], { modules = ["api", "workers"], allow_same = true }, ["app"]]\n'
        )
        assert check_crate(root / "services/demo") == [], "allow_same permits peers"
    print("check-layers: self-test ok")
    return 0


def main(argv: list[str]) -> int:
    if argv[1:2] == ["--self-test"]:
        return self_test()
    root = Path(argv[1]) if len(argv) > 1 else Path(__file__).resolve().parent.parent
    return check_root(root)


if __name__ == "__main__":
    sys.exit(main(sys.argv))
