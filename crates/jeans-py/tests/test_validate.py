"""jeans.validate: the problems of `jeans validate` from Python, the same checks and
figure bytes as the program (with JEANS_BIN), and its argument errors."""

import hashlib
import os
import pathlib
import subprocess

import pytest

import jeans


def test_sink_binary_passes():
    # Two sinks on a Kepler orbit: exact references (period, energy, angular momentum).
    r = jeans.validate("sink_binary")
    assert r["problem"] == "sink_binary" and r["n"] == 2
    assert r["checks"] and all(c["passed"] for c in r["checks"]), r["checks"]
    for c in r["checks"]:
        assert c["why"] and c["tolerance"] >= 0
    assert all(f.endswith(".png") for f in r["figures"])


def test_same_checks_and_figures_as_the_program(tmp_path):
    binary = os.environ.get("JEANS_BIN")
    if not binary:
        pytest.skip("JEANS_BIN (the jeans program) not set")
    out = subprocess.run([binary, "validate", "polytrope", "--n", "300", "--output",
                          str(tmp_path / "cli")], capture_output=True, text=True)
    r = jeans.validate("polytrope", n=300, out_dir=tmp_path / "py", threads=1)
    lines = [l for l in out.stdout.splitlines() if l.startswith("polytrope: ")]
    assert len(lines) == len(r["checks"])
    for line, c in zip(lines, r["checks"]):
        # "problem: name: value (tolerance t) ok|FAILED", the value to 4 digits (Rust's {:.3e}).
        head, rest = line[len("polytrope: "):].rsplit(": ", 1)
        assert head == c["name"], (line, c)
        assert float(rest.split(" ")[0]) == float(f"{c['value']:.3e}"), (line, c)
        assert rest.endswith("ok") == c["passed"], (line, c)
    for f in r["figures"]:
        name = pathlib.Path(f).name
        digest = lambda p: hashlib.sha256(pathlib.Path(p).read_bytes()).hexdigest()
        assert digest(f) == digest(tmp_path / "cli" / name), name


def test_bad_arguments():
    with pytest.raises(ValueError, match="not a validation problem"):
        jeans.validate("sod")
    with pytest.raises(ValueError, match="n = 0 must be >= 1"):
        jeans.validate("polytrope", n=0)
    with pytest.raises(ValueError, match="viscosity_switch"):
        jeans.validate("polytrope", n=100, viscosity_switch="balsara")
    with pytest.raises(TypeError):
        jeans.validate("polytrope", n="many")
