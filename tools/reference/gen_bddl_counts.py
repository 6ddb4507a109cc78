"""Reference counts for noir-bddl, from BEHAVIOR's own BDDL parser (PyPI `bddl` 3.6.0,
bddl/parsing.py: scan_tokens, parse_problem, package_predicates).

Reads every ../shared/data/bddl/activity_definitions/<task>/problem<N>.bddl and writes one row per
file to shared/bddl/tests/fixtures/bddl_counts.json. shared/bddl/tests/real_definitions.rs parses
the same files with noir-bddl and requires every row to agree. Definitions (both sides):

- n_objects: distinct declared instance names (parse_problem's {synset: [names]} values as a
  set; passing_out_drinks declares `beer_bottle.n.01_1` twice, which is one object).
- n_init_atoms: entries of :init; `(not (atom))` counts as one (len of parse_problem's init).
- n_goal_atoms: atom occurrences in the goal formula as written (not grounded over objects):
  leaves of the tree walked like bddl_verification._get_atoms_in_goal (copied below, as that module
  needs pandas). parse_problem keeps only the first formula of :goal; loading_the_car has two,
  so the formulas after the first are taken from scan_tokens and counted too (noir-bddl reads
  several goal formulas as their conjunction).
- fnv1a64: FNV-1a 64-bit hash of a canonical text, so names and structure agree too, not only
  counts. Lines: `problem <name>`, `domain omnigibson`, `objects`, `<name> <synset>` sorted by
  name, `init`, each init literal, `goal`, each goal conjunct (nested top-level `and`s
  flattened). Formulas are written `(head item item)` with single spaces, `(n)` counts as
  written, every `?` removed and everything lowercase (the reference lowercases its input).
  `--show task/problem0.bddl` prints that text for one file.

    python3 -m venv build/bddl-venv
    build/bddl-venv/bin/pip install --no-deps bddl==3.6.0 future==1.0.0
    build/bddl-venv/bin/python tools/reference/gen_bddl_counts.py

(--no-deps: parsing needs only the standard library, and `future` for bddl/__init__'s import;
the declared dependencies, networkx, nltk, jupytext, pytest, are not needed here.)
"""

import contextlib
import filecmp
import io
import json
import pathlib
import re
import sys

import bddl
from bddl.parsing import package_predicates, parse_problem, scan_tokens

ROOT = pathlib.Path(__file__).resolve().parents[2]
SRC = ROOT.parent / "shared/data/bddl/activity_definitions"
OUT = ROOT / "shared/bddl/tests/fixtures/bddl_counts.json"
DOMAIN = "omnigibson"
FILE_RE = re.compile(r"problem(\d+)\.bddl")


def goal_atoms(expr, atoms):
    """bddl_verification._get_atoms_in_goal's traversal (bddl 3.6.0)."""
    if all(type(sub) == str for sub in expr):
        atoms.append(expr)
    elif expr[0] in ["and", "or"]:
        for sub in expr[1:]:
            goal_atoms(sub, atoms)
    elif expr[0] in ["forall", "exists", "forn", "forpairs", "fornpairs"]:
        goal_atoms(expr[-1], atoms)
    elif expr[0] == "imply":
        goal_atoms(expr[1], atoms)
        goal_atoms(expr[2], atoms)
    elif expr[0] == "not":
        goal_atoms(expr[1], atoms)
    else:
        raise ValueError(f"Unhandled logic operator {expr[0]}")


def render(expr):
    if isinstance(expr, str):
        return expr.replace("?", "")
    return "(" + " ".join(render(e) for e in expr) + ")"


def conjuncts(expr):
    if isinstance(expr, list) and expr and expr[0] == "and":
        return [c for e in expr[1:] for c in conjuncts(e)]
    return [expr]


def fnv1a64(text):
    h = 0xCBF29CE484222325
    for b in text.encode("utf-8"):
        h = ((h ^ b) * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return f"{h:016x}"


def reference(path):
    """The row for one file and its canonical text, from bddl's parser."""
    task, n = path.parent.name, int(FILE_RE.fullmatch(path.name).group(1))
    text = path.read_text()
    printed = io.StringIO()
    # parse_problem prints unrecognised top-level tokens (wash_a_baseball_cap's stray `\`).
    with contextlib.redirect_stdout(printed):
        name, objects, init, goal = parse_problem(task, n, DOMAIN, predefined_problem=text)
    goal_section = next(g for g in scan_tokens(string=text) if isinstance(g, list) and g[0] == ":goal")
    for extra in goal_section[2:]:
        package_predicates(extra, goal, "", "goals")
    atoms = []
    for expr in goal:
        goal_atoms(expr, atoms)
    declared = sorted({(inst, synset) for synset, insts in objects.items() for inst in insts})
    lines = [f"problem {name}", f"domain {DOMAIN}", "objects"]
    lines += [f"{inst} {synset}" for inst, synset in declared]
    lines += ["init"] + [render(lit) for lit in init]
    lines += ["goal"] + [render(c) for expr in goal for c in conjuncts(expr)]
    canonical = "\n".join(lines).lower()
    row = {
        "file": f"{task}/{path.name}",
        "n_objects": len(declared),
        "n_init_atoms": len(init),
        "n_goal_atoms": len(atoms),
        "fnv1a64": fnv1a64(canonical),
    }
    return row, canonical, printed.getvalue().strip()


def main():
    files = sorted(SRC.glob("*/problem*.bddl"))
    if len(sys.argv) == 3 and sys.argv[1] == "--show":
        print(reference(SRC / sys.argv[2])[1])
        return
    rows, notes = [], []
    packaged = pathlib.Path(bddl.__file__).parent / "activity_definitions"
    differing = [f for f in files if not filecmp.cmp(f, packaged / f.parent.name / f.name, shallow=False)]
    for f in files:
        row, _, printed = reference(f)
        rows.append(row)
        if printed:
            notes.append(f"{row['file']}: bddl printed {printed!r}")
    body = ",\n".join("    " + json.dumps(r) for r in rows)
    OUT.write_text(
        "{\n"
        f'  "reference": "bddl {bddl_version()} (bddl/parsing.py), see tools/reference/gen_bddl_counts.py",\n'
        f'  "n_files": {len(rows)},\n'
        f'  "rows": [\n{body}\n  ]\n'
        "}\n"
    )
    print(f"{len(rows)} files -> {OUT.relative_to(ROOT)}; {len(differing)} differ from the package's copies")
    for note in notes:
        print(note)


def bddl_version():
    from importlib.metadata import version

    return version("bddl")


if __name__ == "__main__":
    main()
