"""Fuzzes `stereovo batch`'s manifests (TOML and CSV) with atheris: any text gives jobs whose
names are valid, unique folder names, or a ManifestError/ValueError naming the problem; nothing
else is raised. `pip install atheris`, then

    python fuzz/manifest_fuzz.py -max_total_time=60
"""

import os
import sys
import tempfile

import atheris

with atheris.instrument_imports():
    from stereovo_rs import batch

DIR = tempfile.mkdtemp(prefix="stereovo-manifest-fuzz-")


def one(data: bytes) -> None:
    if not data:
        return
    path = os.path.join(DIR, "m.csv" if data[0] & 1 else "m.toml")
    with open(path, "wb") as f:
        f.write(data[1:])
    try:
        jobs = batch.plan(manifest=path)
    except (batch.ManifestError, ValueError):
        return
    names = [j.name for j in jobs]
    assert len(set(names)) == len(names), names
    for n in names:
        assert batch.valid_name(n), n


if __name__ == "__main__":
    atheris.Setup(sys.argv, one)
    atheris.Fuzz()
