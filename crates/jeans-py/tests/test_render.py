"""jeans.render: jeans-io's renderer (the projection of `jeans render`) on numpy arrays.

Checked against physics (mass conservation, a single kernel's analytic column integral,
averages), against `jeans render` itself (the same PNG bytes and the same map bits for a
snapshot written by the `jeans` binary: $JEANS_BIN, which run_tests.sh exports when the
release build is there), and for its argument errors.
"""

import os
import subprocess
import threading
import time

import numpy as np
import pytest

import jeans
from reference import kernel_w


@pytest.fixture(scope="module")
def sphere():
    p = jeans.ics.uniform_sphere(5000, seed=4)
    rho, h = jeans.density(p["pos"], p["mass"])
    return p["pos"], p["mass"], h


def pixel_area(ext, img):
    return (ext[1] - ext[0]) / img.shape[1] * (ext[3] - ext[2]) / img.shape[0]


# ------------------------------------------------------------ physics


@pytest.mark.parametrize("resolution", [7, 64, 301])
@pytest.mark.parametrize("kernel", ["wendland_c2", "cubic_spline"])
def test_column_density_conserves_mass(sphere, resolution, kernel):
    """Every particle's footprint is normalised to its exact mass on the pixel grid (a
    footprint holding no pixel centre goes into its own pixel), so with every kernel
    inside the window the pixels add up to the total mass to round-off: N = 5000 positive
    terms summed in double, relative error ~1e-13; 1e-11 leaves a margin. At resolution 7
    the kernels (2h ~ 0.3) are smaller than a pixel (0.57), at 301 about 20 pixels across."""
    pos, mass, h = sphere
    assert np.max(np.linalg.norm(pos, axis=1) + 2 * h) < 1.9  # all kernels inside [-2, 2]^2
    img, ext = jeans.render(pos, mass, h, width=4.0, center=(0, 0, 0), resolution=resolution,
                            kernel=kernel, return_extent=True)
    assert img.shape == (resolution, resolution) and img.dtype == np.float64
    assert ext == (-2.0, 2.0, -2.0, 2.0)
    assert img.sum() * pixel_area(ext, img) == pytest.approx(mass.sum(), rel=1e-11)
    assert np.all(img >= 0)


def test_clipped_window_holds_less(sphere):
    """A window cutting the sphere holds the mass of the kernels inside it, no more."""
    pos, mass, h = sphere
    img, ext = jeans.render(pos, mass, h, width=1.0, center=(0, 0, 0), resolution=100,
                            return_extent=True)
    inside = np.all(np.abs(pos[:, :2]) + 2 * h[:, None] < 0.5, axis=1)
    touching = np.all(np.abs(pos[:, :2]) - 2 * h[:, None] < 0.5, axis=1)
    total = img.sum() * pixel_area(ext, img)
    assert mass[inside].sum() < total < mass[touching].sum()


def column_integral(name, R, h):
    """Sigma(R) = int W(sqrt(R^2 + z^2), h) dz through a unit mass, by composite
    Gauss-Legendre (split at the cubic spline's knot r = h)."""
    x, w = np.polynomial.legendre.leggauss(16)
    H = 2 * h
    zmax = np.sqrt(max(H * H - R * R, 0.0))
    knots = [0.0, np.sqrt(max(h * h - R * R, 0.0)), zmax]
    total = 0.0
    for a, b in zip(knots[:-1], knots[1:]):
        edges = np.linspace(a, b, 33)
        for lo, hi in zip(edges[:-1], edges[1:]):
            z = 0.5 * (hi - lo) * x + 0.5 * (hi + lo)
            total += 0.5 * (hi - lo) * np.sum(w * kernel_w(name, np.sqrt(R * R + z * z), h))
    return 2 * total


@pytest.mark.parametrize("kernel", ["wendland_c2", "cubic_spline", "wendland_c6"])
def test_single_particle_is_the_kernels_column_integral(kernel):
    """One particle of mass 2 at a pixel centre, H = 2h = 1 (50 pixels): the map at pixels
    R away is m Sigma(R). The pixel values are the projected kernel at the pixel centres
    (tabulated at 4096 points, interpolated linearly: ~1e-6 of F(0)) times the footprint's
    normalisation (the pixel sum against the exact mass: a midpoint rule, ~(dx/H)^2 / 24
    ~ 2e-5 here), so 1e-4 relative, and 1e-6 of the peak absolute near the edge."""
    m, h = 2.0, 0.5
    dx = 0.02
    x0 = np.array([[0.01, 0.01, 0.3]])  # the centre of pixel (row 99, column 100)
    img = jeans.render(x0, [m], [h], width=4.0, center=(0, 0, 0), resolution=200, kernel=kernel)
    peak = m * column_integral(kernel, 0.0, h)
    for di, dj in [(0, 0), (7, 0), (0, -12), (15, 20), (-30, 10), (40, 25), (49, 0), (51, 0)]:
        R = dx * np.hypot(di, dj)
        want = m * column_integral(kernel, R, h) if R < 2 * h else 0.0
        got = img[99 - dj, 100 + di]  # row 0 at the top: +y is up
        assert got == pytest.approx(want, rel=1e-4, abs=1e-6 * peak), (di, dj, got, want)
    assert img.sum() * dx * dx == pytest.approx(m, rel=1e-13)


def test_image_orientation_and_axes():
    """Seen from +axis: z: x right, y up; x: y right, z up; y: z right, x up; row 0 at the
    top. A kernel smaller than a pixel goes whole into the pixel holding it."""
    x = np.array([[0.525, 0.275, -0.325]])
    expected = {"z": (14, 30), "x": (26, 25), "y": (9, 13)}  # (row, column), 0.05 pixels
    for axis, at in expected.items():
        img = jeans.render(x, [1.0], [0.01], axis=axis, width=2.0, center=(0, 0, 0), resolution=40)
        assert np.count_nonzero(img) == 1 and np.unravel_index(np.argmax(img), img.shape) == at
        assert img.max() * 0.05**2 == pytest.approx(1.0, rel=1e-14)


def test_density_slice_of_a_uniform_glass_sphere():
    """A slice through a uniform sphere on a glass (M = R = 1) is flat at 3M/4piR^3: the
    glass's SPH density scatters by 0.3-0.5% and is 0.2-0.3% low (the Wendland bias
    correction), so 1% on the mean, and 3% on every pixel of the centred window (its
    corners, at r = 0.71, are more than a kernel, 2h ~ 0.2, inside the surface)."""
    p = jeans.ics.uniform_gas_sphere(5000)
    rho, h = jeans.density(p["pos"], p["mass"])
    rho0 = 3 / (4 * np.pi)
    for c in [(0, 0, 0), (0.1, 0.2, 0.05)]:
        img = jeans.render(p["pos"], p["mass"], h, quantity="density_slice", width=1.0,
                           center=c, resolution=64)
        assert img.mean() == pytest.approx(rho0, rel=0.01)
        if c == (0, 0, 0):
            assert np.allclose(img, rho0, rtol=0.03)


def test_mass_weighted_field(sphere):
    pos, mass, h = sphere
    const = jeans.render(pos, mass, h, quantity="mass_weighted", field=np.full(len(mass), 3.5),
                         width=3.0, center=(0, 0, 0), resolution=50)
    sigma = jeans.render(pos, mass, h, width=3.0, center=(0, 0, 0), resolution=50)
    assert np.allclose(const[sigma > 0], 3.5, rtol=1e-13, atol=0) and np.all(const[sigma == 0] == 0)
    # A linear field: its mass-weighted average along z is the field of the pixel, about.
    lin = jeans.render(pos, mass, h, quantity="mass_weighted", field=pos[:, 0], width=1.0,
                       center=(0, 0, 0), resolution=20)
    xs = -0.5 + (np.arange(20) + 0.5) / 20
    assert np.allclose(np.median(lin, axis=0), xs, atol=0.03)


def test_automatic_window_periodic_and_threads():
    rng = np.random.default_rng(2)
    pos = rng.random((3000, 3)) * [2.0, 1.0, 1.0]
    mass = np.full(3000, 1 / 3000)
    rho, h = jeans.density(pos, mass, box=(2.0, 1.0, 1.0))
    img, ext = jeans.render(pos, mass, h, box=(2.0, 1.0, 1.0), resolution=64, return_extent=True)
    assert img.shape == (32, 64) and ext == (0.0, 2.0, 0.0, 1.0)
    # Periodic images: the whole mass lands in the box whatever the positions' image.
    assert img.sum() * pixel_area(ext, img) == pytest.approx(1.0, rel=1e-11)
    shifted = jeans.render(pos + [2.0, -1.0, 3.0], mass, h, box=(2.0, 1.0, 1.0), resolution=64)
    assert np.allclose(shifted, img, rtol=1e-12)
    one = jeans.render(pos, mass, h, box=(2.0, 1.0, 1.0), resolution=64, threads=1)
    two = jeans.render(pos, mass, h, box=(2.0, 1.0, 1.0), resolution=64, threads=2)
    assert np.array_equal(one, two) and np.array_equal(one, img)


def test_save_writes_a_png(sphere, tmp_path):
    pos, mass, h = sphere
    out = tmp_path / "sigma.png"
    img = jeans.render(pos, mass, h, resolution=64, save=out, title="a sphere")
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 1000
    assert np.array_equal(img, jeans.render(pos, mass, h, resolution=64))


def test_gil_is_released(sphere):
    pos, mass, h = sphere
    args = (pos, mass, h)
    done, gaps = threading.Event(), []

    def work():
        t0 = time.perf_counter()
        jeans.render(*args, resolution=768, threads=1)
        work.seconds = time.perf_counter() - t0
        done.set()

    t = threading.Thread(target=work)
    t.start()
    last, ticks = time.perf_counter(), 0
    while not done.is_set():
        now = time.perf_counter()
        gaps.append(now - last)
        last, ticks = now, ticks + 1
        time.sleep(0.001)
    t.join()
    assert work.seconds > 0.05, "the call was too short to tell"
    assert max(gaps[1:] or [0]) < 0.5 * work.seconds and ticks > 10, (max(gaps), work.seconds)


# ------------------------------------------------------------ against `jeans render`

JEANS_BIN = os.environ.get("JEANS_BIN")
needs_bin = pytest.mark.skipif(not JEANS_BIN, reason="JEANS_BIN (the jeans binary) is not set")


@pytest.fixture(scope="module", params=["turbulent_cloud", "sod"])
def snapshot(request, tmp_path_factory):
    """An isolated cloud (a run to t = 0, which writes the snapshot with its h) and a
    periodic 2:1:1 box (`jeans ic sod`: its h is in the file), both by the jeans binary."""
    d = tmp_path_factory.mktemp(request.param)
    if request.param == "sod":
        path = d / "sod.hdf5"
        cmd = [JEANS_BIN, "ic", "sod", "--resolution", "12", "-o", str(path)]
    else:
        params = d / "cloud.toml"
        params.write_text('[initial_conditions]\nkind = "turbulent_cloud"\nparticles = 2000\n'
                          'turbulence_grid = 16\n[time]\nt_end = 0.0\n')
        path = d / "out" / "snapshot_0000.hdf5"
        cmd = [JEANS_BIN, "run", str(params), "-o", str(d / "out")]
    subprocess.run(cmd, check=True, capture_output=True)
    return path


@needs_bin
def test_render_final_png_is_render_snapshots(snapshot):
    """`jeans run` leaves render_final.png: column density along z, 512 pixels."""
    final = snapshot.parent / "render_final.png"
    if not final.exists():
        pytest.skip("no run for this snapshot")
    ours = snapshot.parent / "ours.png"
    jeans.render_snapshot(snapshot, save=ours)
    assert ours.read_bytes() == final.read_bytes()


CLI_CASES = [
    ({}, []),
    ({"quantity": "density_slice", "axis": "x", "resolution": 96},
     ["--quantity", "density_slice", "--axis", "x", "--resolution", "96"]),
    ({"quantity": "temperature", "width": 1.5, "center": (0.1, -0.2, 0.0), "resolution": 80},
     ["--quantity", "temperature", "--width", "1.5", "--centre", "0.1,-0.2,0", "--resolution", "80"]),
    ({"quantity": "density_slice", "center": (0.3, 0.4, 0.5), "width": 0.8, "resolution": 50},
     ["--quantity", "density_slice", "--centre", "0.3,0.4,0.5", "--width", "0.8", "--resolution", "50"]),
    ({"axis": "y", "mass_fraction": 1.0, "resolution": 120, "range": (1e-3, 10.0)},
     ["--axis", "y", "--mass-fraction", "1", "--resolution", "120", "--range", "1e-3,10"]),
]


@needs_bin
@pytest.mark.parametrize("case", range(len(CLI_CASES)))
def test_same_picture_as_jeans_render(snapshot, tmp_path, case):
    """render_snapshot(save=) writes the bytes `jeans render` writes, and jeans.render on the
    snapshot's arrays (read_snapshot) gives the same map, bit for bit."""
    kw, flags = CLI_CASES[case]
    cli, ours = tmp_path / "cli.png", tmp_path / "py.png"
    subprocess.run([JEANS_BIN, "render", str(snapshot), "-o", str(cli), *flags], check=True,
                   capture_output=True)
    img = jeans.render_snapshot(snapshot, save=ours, **kw)
    assert ours.read_bytes() == cli.read_bytes()
    s = jeans.read_snapshot(snapshot)
    assert s["kernel"] in jeans.KERNELS and s["time"] == 0.0 and np.all(s["h"] > 0)
    arr_kw = {k: v for k, v in kw.items() if k != "range"}
    if kw.get("quantity") == "temperature":
        arr_kw.update(quantity="mass_weighted", field=s["u"])
    from_arrays = jeans.render(s["pos"], s["mass"], s["h"], kernel=s["kernel"], box=s["box"],
                               **arr_kw)
    assert from_arrays.shape == img.shape and np.array_equal(from_arrays, img)


# ------------------------------------------------------------ errors

N = 40
POS = np.random.default_rng(0).random((N, 3))
M = np.full(N, 1.0 / N)
H = np.full(N, 0.1)


def with_value(a, i, v):
    a = a.copy()
    a[i] = v
    return a


ERRORS = [
    (lambda: jeans.render(POS[:, :2], M, H), ValueError, "pos: expected an array of shape (N, 3), got shape (40, 2)"),
    (lambda: jeans.render(POS, M[:-1], H), ValueError, "mass: expected shape (40,), one value per row of pos, got shape (39,)"),
    (lambda: jeans.render(POS, M, H[:5]), ValueError, "h: expected shape (40,)"),
    (lambda: jeans.render(with_value(POS, 3, np.nan), M, H), ValueError, "pos: particle 3 has position"),
    (lambda: jeans.render(POS, with_value(M, 2, np.nan), H), ValueError, "mass: particle 2 has mass = NaN"),
    (lambda: jeans.render(POS, M, with_value(H, 5, -0.1)), ValueError, "h: particle 5 has h = -0.1 (must be finite and positive)"),
    (lambda: jeans.render(POS, M, with_value(H, 0, 0.0)), ValueError, "h: particle 0 has h = 0"),
    (lambda: jeans.render(POS, M, H, resolution=0), ValueError, "resolution = 0 must be 1 to 16384"),
    (lambda: jeans.render(POS, M, H, resolution=2.5), TypeError, "resolution = 2.5: expected an integer"),
    (lambda: jeans.render(POS, M, H, quantity="temperature"), ValueError,
     'quantity = "temperature": must be one of "column_density", "density_slice", "mass_weighted"'),
    (lambda: jeans.render(POS, M, H, axis="w"), ValueError, 'axis = "w": must be "x", "y" or "z"'),
    (lambda: jeans.render(POS, M, H, axis=2), TypeError, "axis = 2: expected a str"),
    (lambda: jeans.render(POS, M, H, width=-1.0), ValueError, "width = -1 must be finite and > 0"),
    (lambda: jeans.render(POS, M, H, center=(0, 1)), ValueError, "center = (0, 1): expected three finite numbers"),
    (lambda: jeans.render(POS, M, H, center=(0, np.inf, 1)), ValueError, "center = (0, inf, 1)"),
    (lambda: jeans.render(POS, M, H, mass_fraction=0.0), ValueError, "mass_fraction = 0 must be in (0, 1]"),
    (lambda: jeans.render(POS, M, H, range=(1.0, 0.5)), ValueError, "range = (1.0, 0.5): expected (min, max) with 0 < min < max"),
    (lambda: jeans.render(POS, M, H, quantity="mass_weighted"), ValueError, 'field: quantity "mass_weighted" needs a field'),
    (lambda: jeans.render(POS, M, H, field=H), ValueError, 'field: only quantity "mass_weighted" takes a field'),
    (lambda: jeans.render(POS, M, H, quantity="mass_weighted", field=with_value(H, 7, np.inf)), ValueError,
     "field: particle 7 has value inf (must be finite)"),
    (lambda: jeans.render(POS, M, H, kernel="gauss"), ValueError, 'kernel = "gauss": must be one of'),
    (lambda: jeans.render(POS, M, H, box=0.0), ValueError, "box = 0.0: side lengths must be finite and > 0"),
    (lambda: jeans.render(np.zeros((0, 3)), [], []), ValueError, "pos: no particles to render"),
    (lambda: jeans.render(POS, M, H, save=3), TypeError, "save = 3: expected a path"),
    (lambda: jeans.render(POS.astype(int), M, H), TypeError, "pos: expected an array of floats"),
    (lambda: jeans.render_snapshot("no/such/file.hdf5"), FileNotFoundError, "no/such/file.hdf5: no such file"),
    (lambda: jeans.render_snapshot("x.hdf5", quantity="mass_weighted"), ValueError,
     'quantity = "mass_weighted": must be one of "column_density", "density_slice", "temperature"'),
    (lambda: jeans.render_snapshot("x.hdf5", mu=-1.0), ValueError, "mu = -1 must be finite and > 0"),
    (lambda: jeans.read_snapshot("no/such/file.hdf5"), FileNotFoundError, "no such file"),
]


@pytest.mark.parametrize("case", ERRORS)
def test_bad_arguments(case):
    call, exc, fragment = case
    with pytest.raises(exc) as e:
        call()
    assert fragment in str(e.value)


def test_not_a_snapshot(tmp_path):
    bad = tmp_path / "bad.hdf5"
    bad.write_bytes(b"not hdf5")
    with pytest.raises(ValueError) as e:
        jeans.render_snapshot(bad)
    assert "bad.hdf5" in str(e.value) or "HDF5" in str(e.value) or "signature" in str(e.value)
