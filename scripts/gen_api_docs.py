#!/usr/bin/env python3
"""Generates docs/API.md from the .pyi stubs' signatures and docstrings (the stubs are checked
against the compiled module by mypy.stubtest, so the reference cannot drift from the code).

    python scripts/gen_api_docs.py            # writes docs/API.md
    python scripts/gen_api_docs.py --check    # fails if docs/API.md is out of date
"""

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STUB = ROOT / "python" / "stereovo_rs" / "_stereovo_rs.pyi"
SYNTH = ROOT / "python" / "stereovo_rs" / "synth.py"
BATCH = ROOT / "python" / "stereovo_rs" / "batch.py"
OUT = ROOT / "docs" / "API.md"


def sig(fn: ast.FunctionDef) -> str:
    args = ast.unparse(fn.args)
    ret = f" -> {ast.unparse(fn.returns)}" if fn.returns else ""
    return f"{fn.name}({args}){ret}"


def doc_of(node) -> str:
    d = ast.get_docstring(node)
    return d.strip() if d else ""


def render_module(path: Path, prefix: str) -> list:
    tree = ast.parse(path.read_text())
    out = []
    for node in tree.body:
        if isinstance(node, ast.ClassDef):
            if node.name.startswith("_"):
                continue
            bases = ", ".join(ast.unparse(b) for b in node.bases)
            out.append(f"### `{prefix}{node.name}`" + (f" ({bases})" if bases else ""))
            if doc_of(node):
                out.append("\n" + doc_of(node))
            fields = []
            for item in node.body:
                if isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name):
                    fields.append(f"- `{item.target.id}: {ast.unparse(item.annotation)}`")
                elif isinstance(item, ast.FunctionDef) and not (item.name.startswith("_") and item.name != "__new__"):
                    is_prop = any(ast.unparse(d) == "property" for d in item.decorator_list)
                    name = item.name if item.name != "__new__" else node.name
                    if is_prop:
                        line = f"- `{item.name}: {ast.unparse(item.returns)}` (read-only)"
                    else:
                        s = sig(item).replace("__new__(cls, ", f"{name}(").replace("__new__(cls)", f"{name}()")
                        line = f"- `{s}`"
                    if doc_of(item):
                        line += " — " + doc_of(item).replace("\n", " ")
                    fields.append(line)
            if fields:
                out.append("")
                out.extend(fields)
            out.append("")
        elif isinstance(node, ast.FunctionDef) and not node.name.startswith("_"):
            out.append(f"### `{prefix}{sig(node)}`")
            if doc_of(node):
                out.append("\n" + doc_of(node))
            out.append("")
    return out


def main() -> int:
    lines = ["# stereovo_rs — Python API", "", "Generated from the type stubs by `scripts/gen_api_docs.py`; do not edit.", ""]
    lines += ["## `stereovo_rs`", ""] + render_module(STUB, "")
    lines += ["## `stereovo_rs.synth`", "", doc_of(ast.parse(SYNTH.read_text())), ""] + render_module(SYNTH, "synth.")
    lines += ["## `stereovo_rs.batch`", "", doc_of(ast.parse(BATCH.read_text())), ""] + render_module(BATCH, "batch.")
    text = "\n".join(lines).rstrip() + "\n"
    if "--check" in sys.argv:
        if not OUT.exists() or OUT.read_text() != text:
            print("docs/API.md is out of date: run python scripts/gen_api_docs.py")
            return 1
        return 0
    OUT.write_text(text)
    print(f"wrote {OUT.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
