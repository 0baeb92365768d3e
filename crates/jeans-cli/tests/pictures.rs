//! `jeans render`, `jeans plot`, `jeans info` and the pictures a run leaves, end to end on
//! the output of a real (tiny) run; and one clear error for each kind of bad input.

#[allow(dead_code)]
mod common;
use common::{collapse_three_steps, jeans, jeans_ok, run_ok, scratch, stderr, write_file};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The rotating-collapse example (open boundary, self-gravity) at the smallest resolution
/// for 3 steps, run once for all the tests of this file.
fn collapse_output() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = scratch("collapse");
        let params = write_file(&dir, "collapse.toml", collapse_three_steps());
        let out_dir = dir.join("out");
        let out = run_ok(&params, &out_dir);
        assert!(
            !stderr(&out).contains("warning: could not draw"),
            "{}",
            stderr(&out)
        );
        out_dir
    })
}

/// Decodes a PNG file: (width, height, RGB bytes).
fn decode(path: &Path) -> (usize, usize, Vec<u8>) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut reader = png::Decoder::new(std::io::Cursor::new(bytes))
        .read_info()
        .unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb);
    buf.truncate(info.buffer_size());
    (info.width as usize, info.height as usize, buf)
}

/// Distinct colours in an RGB buffer: a picture, not a blank.
fn colours(rgb: &[u8]) -> usize {
    let mut c: Vec<&[u8]> = rgb.chunks(3).collect();
    c.sort();
    c.dedup();
    c.len()
}

#[test]
fn run_leaves_a_render_and_a_budget_plot() {
    let out = collapse_output();
    let (w, h, rgb) = decode(&out.join("render_final.png"));
    // Open boundary: a square window of 512 pixels.
    assert_eq!((w, h), jeans_io::render::figure_size(512, 512));
    assert!(colours(&rgb) > 50);
    let (w, h, rgb) = decode(&out.join("energy.png"));
    assert_eq!((w, h), jeans_io::plot::figure_size());
    assert!(colours(&rgb) > 4);
}

#[test]
fn render_each_quantity_and_axis() {
    let out = collapse_output();
    let snap = out.join("snapshot_0001.hdf5");
    let dir = scratch("quantities");
    for (q, axis) in [
        ("column_density", "x"),
        ("density_slice", "y"),
        ("temperature", "z"),
    ] {
        let png = dir.join(format!("{q}.png"));
        let o = jeans(&[
            "render",
            snap.to_str().unwrap(),
            "-o",
            png.to_str().unwrap(),
            "--quantity",
            q,
            "--axis",
            axis,
            "--resolution",
            "96",
        ]);
        assert!(o.status.success(), "{q}: {}", stderr(&o));
        let (w, h, rgb) = decode(&png);
        assert_eq!((w, h), jeans_io::render::figure_size(96, 96), "{q}");
        // The isothermal run's u is uniform, so its map is one colour plus the figure's.
        assert!(
            colours(&rgb) > if q == "temperature" { 3 } else { 30 },
            "{q}"
        );
    }
    // A window given by hand: centre and width.
    let png = dir.join("zoom.png");
    jeans_ok(&[
        "render",
        snap.to_str().unwrap(),
        "-o",
        png.to_str().unwrap(),
        "--centre",
        "-0.1,0,0.05",
        "--width",
        "0.5",
        "--resolution",
        "64",
    ]);
    assert_eq!(decode(&png).0, jeans_io::render::figure_size(64, 64).0);
    std::fs::remove_dir_all(&dir).ok();
}

/// The output folder as an animation: one APNG frame per snapshot, each of the figure's
/// size; two snapshots named one by one give two frames.
#[test]
fn render_a_folder_as_an_animation() {
    let out = collapse_output();
    let dir = scratch("animation");
    let png = dir.join("anim.png");
    jeans_ok(&[
        "render",
        out.to_str().unwrap(),
        "-o",
        png.to_str().unwrap(),
        "--resolution",
        "80",
    ]);
    let snapshots = std::fs::read_dir(out)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "hdf5")
        })
        .count();
    assert!(snapshots >= 2, "{snapshots}");
    let frames = |path: &Path| {
        let bytes = std::fs::read(path).unwrap();
        let mut reader = png::Decoder::new(std::io::Cursor::new(bytes))
            .read_info()
            .unwrap();
        let n = reader.info().animation_control().unwrap().num_frames;
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let mut sizes = Vec::new();
        for _ in 0..n {
            let f = reader.next_frame(&mut buf).unwrap();
            sizes.push((f.width as usize, f.height as usize));
        }
        (n as usize, sizes)
    };
    let (n, sizes) = frames(&png);
    assert_eq!(n, snapshots);
    assert!(sizes
        .iter()
        .all(|s| *s == jeans_io::render::figure_size(80, 80)));
    let two = dir.join("two.png");
    jeans_ok(&[
        "render",
        out.join("snapshot_0000.hdf5").to_str().unwrap(),
        out.join("snapshot_0001.hdf5").to_str().unwrap(),
        "-o",
        two.to_str().unwrap(),
        "--resolution",
        "40",
    ]);
    assert_eq!(frames(&two).0, 2);
    std::fs::remove_dir_all(&dir).ok();
}

/// `jeans plot` on a sinks.csv draws the sink figure.
#[test]
fn plot_a_sinks_csv() {
    let dir = scratch("sinkplot");
    let csv = write_file(
        &dir,
        "sinks.csv",
        "time,id,mass,x,y,z,vx,vy,vz,spin_x,spin_y,spin_z,accreted_mass,formation_time,accretion_rate\n\
         1e0,5,1e-2,0,0,0,0,0,0,0,0,0,0,1,0\n\
         2e0,5,3e-2,0,0,0,0,0,0,0,0,0,2e-2,1,2e-2\n\
         2e0,9,1e-3,0,0,0,0,0,0,0,0,0,0,2,0\n",
    );
    let png = dir.join("sinks.png");
    jeans_ok(&["plot", csv.to_str().unwrap(), "-o", png.to_str().unwrap()]);
    let (w, h, rgb) = decode(&png);
    assert_eq!((w, h), jeans_io::sinkplot::figure_size());
    assert!(colours(&rgb) > 20);
    std::fs::remove_dir_all(&dir).ok();
}

/// The same picture bytes with 1 and 2 threads.
#[test]
fn render_is_thread_count_independent() {
    let snap = collapse_output().join("snapshot_0001.hdf5");
    let dir = scratch("threads");
    let mut files = Vec::new();
    for t in ["1", "2"] {
        let png = dir.join(format!("t{t}.png"));
        jeans_ok(&[
            "render",
            snap.to_str().unwrap(),
            "-o",
            png.to_str().unwrap(),
            "--threads",
            t,
            "--resolution",
            "200",
        ]);
        files.push(std::fs::read(&png).unwrap());
    }
    assert!(
        files[0] == files[1],
        "1 and 2 threads drew different PNG bytes"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn plot_and_info_of_a_run() {
    let out = collapse_output();
    let dir = scratch("plot");
    let png = dir.join("e.png");
    jeans_ok(&[
        "plot",
        out.join("log.csv").to_str().unwrap(),
        "-o",
        png.to_str().unwrap(),
    ]);
    assert_eq!(
        (decode(&png).0, decode(&png).1),
        jeans_io::plot::figure_size()
    );
    let o = jeans_ok(&["info", out.join("snapshot_0001.hdf5").to_str().unwrap()]);
    let text = String::from_utf8_lossy(&o.stdout);
    for needle in [
        "run name: collapse",
        "periodic: no",
        "kernel: wendland_c2",
        "equation of state: isothermal",
        "particles: PartType0 ",
        "total mass: ",
        "density: min ",
        "smoothing length h: min ",
        "centre of mass: [",
        "total momentum: [",
        "kinetic energy: ",
        "thermal energy: ",
    ] {
        assert!(text.contains(needle), "{needle:?} missing from\n{text}");
    }
    // The cloud's mass is normalised to 1.
    let mass: f64 = text
        .lines()
        .find_map(|l| l.trim().strip_prefix("total mass: "))
        .unwrap()
        .parse()
        .unwrap();
    assert!((mass - 1.0).abs() < 1e-12, "total mass {mass}");
    std::fs::remove_dir_all(&dir).ok();
}

/// Exits non-zero with `needles` on stderr, and no panic.
fn fails_with(args: &[&str], needles: &[&str]) {
    let o = jeans(args);
    let e = stderr(&o);
    assert!(!o.status.success(), "{args:?} succeeded");
    assert!(!e.contains("panicked"), "{args:?} panicked: {e}");
    for n in needles {
        assert!(e.contains(n), "{args:?}: {n:?} missing from {e:?}");
    }
}

#[test]
fn bad_inputs_give_one_clear_error() {
    let out = collapse_output();
    let dir = scratch("bad");
    let png = dir.join("x.png");
    let png = png.to_str().unwrap();
    let missing = dir.join("missing.hdf5");
    fails_with(
        &["render", missing.to_str().unwrap(), "-o", png],
        &["missing.hdf5"],
    );
    fails_with(&["info", missing.to_str().unwrap()], &["missing.hdf5"]);
    // A snapshot cut to half its length.
    let bytes = std::fs::read(out.join("snapshot_0001.hdf5")).unwrap();
    let cut = write_file(&dir, "cut.hdf5", &bytes[..bytes.len() / 2]);
    fails_with(&["render", cut.to_str().unwrap(), "-o", png], &["cut.hdf5"]);
    fails_with(&["info", cut.to_str().unwrap()], &["cut.hdf5"]);
    let snap = out.join("snapshot_0001.hdf5");
    let snap = snap.to_str().unwrap();
    fails_with(
        &["render", snap, "-o", png, "--quantity", "pressure"],
        &["pressure"],
    );
    fails_with(
        &["render", snap, "-o", png, "--axis", "w"],
        &["--axis", "w"],
    );
    fails_with(
        &["render", snap, "-o", png, "--centre", "1,2"],
        &["--centre"],
    );
    fails_with(&["render", snap, "-o", png, "--width", "-1"], &["--width"]);
    fails_with(
        &["render", snap, "-o", png, "--resolution", "0"],
        &["--resolution"],
    );
    let nowhere = dir.join("no/such/folder/x.png");
    fails_with(
        &["render", snap, "-o", nowhere.to_str().unwrap()],
        &["cannot write", "x.png"],
    );
    // csv garbage: the file, the line and the column are named.
    let log = std::fs::read_to_string(out.join("log.csv")).unwrap();
    let mut lines: Vec<String> = log.lines().map(String::from).collect();
    let mut fields: Vec<String> = lines[2].split(',').map(String::from).collect();
    fields[3] = "1.2.3".into();
    lines[2] = fields.join(",");
    let bad = write_file(&dir, "bad.csv", lines.join("\n"));
    fails_with(
        &["plot", bad.to_str().unwrap(), "-o", png],
        &["bad.csv:3: column 4 (kinetic)", "1.2.3"],
    );
    let binary = write_file(&dir, "binary.csv", [0xff, 0xfe, 0x00, 0x01]);
    fails_with(
        &["plot", binary.to_str().unwrap(), "-o", png],
        &["binary.csv"],
    );
    fails_with(
        &["plot", missing.to_str().unwrap(), "-o", png],
        &["missing.hdf5"],
    );
    // An empty folder, and a sinks.csv without the columns the plot needs.
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    fails_with(
        &["render", empty.to_str().unwrap(), "-o", png],
        &["empty", "no snapshots"],
    );
    let sinks = write_file(&dir, "sinks.csv", "time,id,x\n0,1,0\n");
    fails_with(
        &["plot", sinks.to_str().unwrap(), "-o", png],
        &["sinks.csv:1: the header has no column \"mass\""],
    );
    fails_with(
        &[
            "render",
            snap,
            snap,
            "-o",
            dir.join("a.gif").to_str().unwrap(),
        ],
        &["a.gif", ".png"],
    );
    fails_with(
        &["render", snap, "-o", png, "--mass-fraction", "0"],
        &["--mass-fraction"],
    );
    assert!(!Path::new(png).exists());
    std::fs::remove_dir_all(&dir).ok();
}
