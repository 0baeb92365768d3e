"""`python -m jeans.bench` runs (a smoke test at N = 2000, not the benchmark): with the peers
(pytreegrav, scipy) where installed, without them otherwise."""

import importlib.util

import pytest

import jeans.bench


@pytest.mark.parametrize("peers", [False, True])
def test_bench_runs_small(peers, capsys):
    rows = jeans.bench.main(["--n", "2000", "--repeats", "1", "--targets", "50"]
                            + ([] if peers else ["--no-peers"]))
    out = capsys.readouterr().out
    codes = {r["code"].split()[0] for r in rows}
    assert {"jeans.gravity", "jeans.density"} <= codes
    assert "| 2e+03 | gravity | jeans.gravity |" in out
    default = next(r for r in rows if r["code"] == "jeans.gravity")
    assert default["p99"] < 2e-3 and default["time"] > 0
    has = {m: importlib.util.find_spec(m) is not None for m in ("pytreegrav", "scipy")}
    assert ("pytreegrav" in codes) == (peers and has["pytreegrav"])
    assert ("scipy" in codes) == (peers and has["scipy"])


def test_direct_reference_is_exact():
    """The force-error reference: the numpy direct sum agrees with gravity_direct."""
    import numpy as np

    p = jeans.ics.plummer(500, seed=3)
    idx = np.array([0, 7, 499])
    ref = jeans.bench.direct_accel(p["pos"], p["mass"], idx, chunk=64)
    acc, _ = jeans.gravity_direct(p["pos"], p["mass"])
    assert np.allclose(ref, acc[idx], rtol=1e-12, atol=0)


def test_gravity_settings_are_rows(capsys):
    rows = jeans.bench.main(["--n", "2000", "--repeats", "1", "--targets", "50", "--no-peers",
                             "--gravity", "4,0.6", "6,0.8", "6,0.8,mixed"])
    capsys.readouterr()
    labels = [r["settings"] for r in rows if r["code"] == "jeans.gravity"]
    assert labels == ["p = 4, theta = 0.6, acc + pot", "p = 6, theta = 0.8, acc + pot",
                      "p = 6, theta = 0.8, mixed, acc + pot"]
    for bad in ["six", "6,0.8,half"]:
        with pytest.raises(SystemExit):
            jeans.bench.main(["--gravity", bad])
