#!/usr/bin/env python3
"""The layering check: fails when a floor of the crate imports one above it, or when files
import each other in a circle.

Floors, from the bottom (each may import only itself and those listed for it):

    base        foundations: error, image, worker pool, SIMD, random numbers
    geometry    camera, pose, rectified stereo types, triangulation, QUEST
    features    kernels: pre-processing, Harris, NCC, Lucas-Kanade, descriptors
    rectify     kernel: the rectification warp
    motion      RANSAC, refinement, two-view bundle adjustment
    params      the nested parameters of every stage
    pipeline    the per-frame stages and the frame loop
    io          beside the pipeline (calibration files, recordings, trajectories, evaluation):
                never imported by it, and it imports only foundations
    synth       the renderer and its rendered rigs (a fixture the faces use)
    cli, python the faces, and lib.rs / bin/

Every `crate::name` path outside comments counts, in `use` lines and inline. Test code (a
`#[cfg(test)] mod tests` block, or a `tests.rs` file) may also use `synth` and `base`, as a
dev-dependency would. A circle is reported among files joined by `crate::` and `super::`
imports; a `mod.rs` naming its own children (declaring, re-exporting) is not an import.

    python3 scripts/check_layers.py [SRC_DIR]     # default: src/ beside this script
    python3 scripts/check_layers.py --self-test   # shows that a wrong import fails
    python3 scripts/check_layers.py --graph       # the imports between floors, counted
"""

import re
import sys
import tempfile
from pathlib import Path

FOUNDATIONS = {"base", "geometry"}
KERNELS = FOUNDATIONS | {"features", "rectify"}
CORE = KERNELS | {"motion", "params", "pipeline"}
ALLOWED = {
    "base": {"base"},
    "geometry": FOUNDATIONS,
    "features": KERNELS - {"rectify"},
    "rectify": KERNELS - {"features"},
    "motion": KERNELS | {"motion"},
    "params": KERNELS | {"motion", "params"},
    "pipeline": CORE,
    "io": FOUNDATIONS | {"io"},
    "synth": CORE | {"io", "synth"},
}
FACES = {"cli", "python", "bin", "lib.rs"}
TEST_EXTRA = {"synth", "base"}

CRATE_PATH = re.compile(r"\bcrate::((?:\w+::)*\w+)")
SUPER_PATH = re.compile(r"\b((?:super::)+)((?:\w+::)*\w+)")
GROUP = re.compile(r"\bcrate::\{([^}]*)\}")


def floor_of(rel: Path) -> str:
    return rel.parts[0] if len(rel.parts) > 1 else rel.name


def module_of(rel: Path) -> list:
    """Module path of a file: src/a/b.rs -> [a, b], src/a/mod.rs -> [a], src/lib.rs -> []."""
    parts = list(rel.with_suffix("").parts)
    if parts[-1] in ("mod", "lib"):
        parts = parts[:-1]
    return parts


def code_lines(text: str):
    """(line number, code, in test) for each line, comments dropped."""
    in_test, depth, pending = False, 0, False
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.split("//", 1)[0]
        stripped = line.strip()
        if stripped.startswith("#[cfg(test)]"):
            pending = True
            continue
        if pending and re.match(r"(pub(\(\w+\))?\s+)?mod\s+\w+\s*\{", stripped):
            in_test, depth = True, 0
        pending = False
        if in_test:
            depth += line.count("{") - line.count("}")
            yield n, line, True
            if depth <= 0:
                in_test = False
            continue
        yield n, line, False


def resolve(files: dict, path: list):
    """The file a module path lands in: the longest prefix that is a file."""
    for k in range(len(path), 0, -1):
        key = tuple(path[:k])
        if key in files:
            return files[key]
    return None


def check(src: Path, floor_edges: dict = None) -> list:
    problems = []
    files = {}
    for f in sorted(src.rglob("*.rs")):
        rel = f.relative_to(src)
        files[tuple(module_of(rel))] = rel
    reexports = root_reexports(src / "lib.rs")
    edges = {}
    for mod, rel in files.items():
        floor = floor_of(rel)
        whole_file_test = rel.name == "tests.rs"
        text = (src / rel).read_text()
        for n, line, in_test in code_lines(text):
            test = in_test or whole_file_test
            targets = [m.group(1).split("::") for m in CRATE_PATH.finditer(line)]
            for g in GROUP.finditer(line):
                targets += [t.strip().split("::") for t in g.group(1).split(",") if t.strip()]
            for path in targets:
                top = path[0]
                if top in ("self", "super", "crate", "{") or not top:
                    continue
                top = reexports.get(top, top)
                if floor_edges is not None and top != floor and (top in ALLOWED or top in FACES):
                    key = (floor, top, "test" if test else "code")
                    floor_edges[key] = floor_edges.get(key, 0) + 1
                allowed = ALLOWED.get(floor)
                if allowed is not None and (top in ALLOWED or top in FACES):
                    if not (top in allowed or (test and top in TEST_EXTRA)):
                        problems.append(
                            f"src/{rel}:{n}: floor `{floor}` imports `{top}` "
                            f"(`crate::{'::'.join(path)}`); {floor} may import only "
                            f"{', '.join(sorted(allowed))}"
                        )
                if not test:
                    tgt = resolve(files, path)
                    if tgt is not None and tgt != rel:
                        edges.setdefault(rel, set()).add(tgt)
            if test:
                continue
            for m in SUPER_PATH.finditer(line):
                ups = m.group(1).count("super::")
                base = list(mod)[: len(mod) - ups] if ups <= len(mod) else []
                tgt = resolve(files, base + m.group(2).split("::"))
                if tgt is None or tgt == rel:
                    continue
                edges.setdefault(rel, set()).add(tgt)
    # A mod.rs declaring or re-exporting its own children is not an import.
    for a in list(edges):
        if a.name == "mod.rs":
            edges[a] = {b for b in edges[a] if b.parent != a.parent and b.parent.parent != a.parent}
    problems += [f"circle of imports: {' -> '.join(map(str, c))}" for c in circles(edges)]
    return problems


def root_reexports(lib: Path) -> dict:
    """Names lib.rs re-exports (`pub use base::error::{Error, Result};`) -> their floor."""
    out = {}
    if not lib.exists():
        return out
    for m in re.finditer(r"pub use (\w+)::([^;]*);", lib.read_text()):
        names = re.findall(r"\w+", m.group(2).split("{")[-1])
        for name in names:
            out[name] = m.group(1)
    return out


def circles(edges: dict) -> list:
    """One cycle per strongly connected group of files (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                out.append(sorted(group) + [sorted(group)[0]])

    for v in list(edges):
        if v not in index:
            visit(v)
    return out


def self_test() -> int:
    """A wrong import, an allowed test import and a circle, in a small tree of its own."""
    with tempfile.TemporaryDirectory() as d:
        src = Path(d) / "src"
        for rel, text in {
            "lib.rs": "pub mod base;\npub mod features;\npub mod pipeline;\n",
            "base/mod.rs": "pub mod image;\n",
            "base/image.rs": "pub struct GrayImage;\n",
            "features/mod.rs": "pub mod harris;\n",
            "features/harris.rs": "use crate::base::image::GrayImage;\n"
            "use crate::pipeline::Frontend; // wrong: a kernel imports the pipeline\n"
            "#[cfg(test)]\nmod tests {\n    use crate::synth::car;\n}\n",
            "pipeline/mod.rs": "mod a;\nmod b;\npub struct Frontend;\n",
            "pipeline/a.rs": "use super::b::B;\npub struct A;\n",
            "pipeline/b.rs": "use super::a::A;\npub struct B;\n",
        }.items():
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            (src / rel).write_text(text)
        problems = check(src)
    wrong = [p for p in problems if "harris.rs:2" in p and "`pipeline`" in p]
    test_flagged = [p for p in problems if "harris.rs:5" in p]
    circle = [p for p in problems if p.startswith("circle") and "a.rs" in p and "b.rs" in p]
    print("\n".join(problems))
    if len(wrong) == 1 and not test_flagged and len(circle) == 1 and len(problems) == 2:
        print("self-test: the wrong import and the circle were found, the test import allowed")
        return 0
    print("self-test FAILED")
    return 1


def main() -> int:
    if sys.argv[1:] == ["--self-test"]:
        return self_test()
    if sys.argv[1:] == ["--graph"]:
        edges = {}
        check(Path(__file__).resolve().parent.parent / "src", edges)
        order = list(ALLOWED) + sorted(FACES)
        for (a, b, kind), n in sorted(edges.items(), key=lambda e: (order.index(e[0][0]), order.index(e[0][1]), e[0][2])):
            print(f"{a:>9} -> {b:<9} {n:3d} {'(tests)' if kind == 'test' else ''}")
        return 0
    src = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parent.parent / "src"
    problems = check(src)
    for p in problems:
        print(p)
    if problems:
        print(f"layering: {len(problems)} problem(s)")
        return 1
    print(f"layering: {sum(1 for _ in src.rglob('*.rs'))} files, every import goes down a floor, no circle")
    return 0


if __name__ == "__main__":
    sys.exit(main())
