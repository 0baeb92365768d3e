//! Checkpoints: everything a run needs to continue bit-identically, in one file
//! (docs/restarts.md).
//!
//! The format is a small versioned binary container rather than HDF5: values are stored as
//! their exact little-endian bytes, a CRC-32 over the whole file catches truncation and
//! corruption before anything is parsed, and nothing but this module ever reads it.
//!
//! ```text
//! "JEANSCKP"  u32 version
//! record*     u16 name length, name (UTF-8), u8 kind (0 bytes, 1 f64, 2 u64, 3 u32),
//!             u64 count, count values (little-endian)
//! "JEANSEND"  u64 length of the file up to here  u32 CRC-32 of everything before it
//! ```
//!
//! [`write_checkpoint`] writes `<file>.tmp` beside the target, syncs it, renames it over the
//! old checkpoint and syncs the folder: a failed or interrupted write leaves the previous
//! checkpoint as it was.

use jeans::boundary::Boundary;
use jeans::hydro::DensityReport;
use jeans::sim::StageTimes;
use jeans::sinks::Sinks;
use jeans::Particles;
use std::borrow::Cow;
use std::collections::HashMap;
use std::fs;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The checkpoint's name inside a run's output folder.
pub const CHECKPOINT_FILE: &str = "checkpoint.jeans";
/// Version of the layout of records this module writes. 2 added the sinks and `accreted`;
/// 3 the particles' `alpha` (the time-dependent viscosity switch). Version 1 files still
/// read (no sinks, `accreted` = 0), and 1 and 2 with `alpha` = 0 (the constant alpha's,
/// the only viscosity they knew).
pub const FORMAT_VERSION: u32 = 3;
/// The oldest version [`decode`] reads.
pub const OLDEST_READABLE_VERSION: u32 = 1;

const MAGIC: &[u8; 8] = b"JEANSCKP";
const END: &[u8; 8] = b"JEANSEND";
/// Magic and version in front, end marker, length and CRC behind.
const FRAME_BYTES: usize = 8 + 4 + 8 + 8 + 4;

/// The state of a run after a completed step.
#[derive(Clone, Debug, PartialEq)]
pub struct Checkpoint<'a> {
    /// The run's parameters as TOML (`RunParams::to_toml_string`).
    pub parameters: String,
    /// `jeans` version that wrote the file (bit-identity holds within one build).
    pub code_version: String,
    pub time: f64,
    pub step: u64,
    /// Energy removed by a fixed (isothermal, barotropic) EOS so far ([`jeans::sim::Simulation::radiated`]).
    pub radiated: f64,
    pub boundary: Boundary,
    /// Gas particles, every field, in the order the simulation holds them (borrowed when
    /// writing, so that a checkpoint costs no copy of the particles).
    pub gas: Cow<'a, Particles>,
    pub collisionless: Cow<'a, Particles>,
    /// Sink particles, every field, in the simulation's order.
    pub sinks: Cow<'a, Sinks>,
    /// Energy taken into sinks so far ([`jeans::sim::Simulation::accreted`]).
    pub accreted: f64,
    pub timers: StageTimes,
    pub last_density: DensityReport,
    /// Snapshots written so far (the next one gets this number).
    pub snapshot_count: u64,
    /// File name (inside the output folder) and time of the last snapshot.
    pub last_snapshot: Option<(String, f64)>,
    /// Simulated time of the next snapshot.
    pub next_output: f64,
    /// Files the run appends to (inside the output folder) and their lengths in bytes at
    /// this checkpoint: a resumed run cuts them back to these lengths.
    pub logs: Vec<(String, u64)>,
    /// Wall-clock seconds the run had taken up to this checkpoint.
    pub wall_seconds: f64,
}

/// A checkpoint that could not be written or read. `Display` names the file.
#[derive(Debug, thiserror::Error)]
#[error("checkpoint {}: {what}", path.display())]
pub struct CheckpointError {
    pub path: PathBuf,
    pub what: String,
}

fn err(path: &Path, what: impl Into<String>) -> CheckpointError {
    CheckpointError {
        path: path.to_path_buf(),
        what: what.into(),
    }
}

// ---------------------------------------------------------------------------
// Records
// ---------------------------------------------------------------------------

enum Data<'a> {
    Bytes(&'a [u8]),
    F64(&'a [f64]),
    Vec3(&'a [[f64; 3]]),
    U64(&'a [u64]),
    U32(&'a [u32]),
    OwnedBytes(Vec<u8>),
    OwnedF64(Vec<f64>),
    OwnedU64(Vec<u64>),
}

const KIND_BYTES: u8 = 0;
const KIND_F64: u8 = 1;
const KIND_U64: u8 = 2;
const KIND_U32: u8 = 3;

fn particle_records<'a>(prefix: &str, p: &'a Particles) -> Vec<(String, Data<'a>)> {
    // Destructured without `..`: a new particle field fails to compile here until it is
    // saved too.
    let Particles {
        id,
        pos,
        vel,
        mass,
        h,
        u,
        acc,
        du_dt,
        rho,
        pressure,
        sound_speed,
        omega,
        div_v,
        curl_v,
        v_sig,
        n_neighbours,
        pot,
        alpha,
    } = p;
    let list = [
        ("id", Data::U64(id)),
        ("pos", Data::Vec3(pos)),
        ("vel", Data::Vec3(vel)),
        ("mass", Data::F64(mass)),
        ("h", Data::F64(h)),
        ("u", Data::F64(u)),
        ("acc", Data::Vec3(acc)),
        ("du_dt", Data::F64(du_dt)),
        ("rho", Data::F64(rho)),
        ("pressure", Data::F64(pressure)),
        ("sound_speed", Data::F64(sound_speed)),
        ("omega", Data::F64(omega)),
        ("div_v", Data::F64(div_v)),
        ("curl_v", Data::F64(curl_v)),
        ("v_sig", Data::F64(v_sig)),
        ("n_neighbours", Data::U32(n_neighbours)),
        ("pot", Data::F64(pot)),
        ("alpha", Data::F64(alpha)),
    ];
    list.into_iter()
        .map(|(name, d)| (format!("{prefix}/{name}"), d))
        .collect()
}

fn sink_records(s: &Sinks) -> Vec<(String, Data<'_>)> {
    // No `..`, as for the particles: a new sink field must be saved too.
    let Sinks {
        id,
        pos,
        vel,
        mass,
        r_acc,
        spin,
        accreted_mass,
        formation_time,
        acc,
        pot,
    } = s;
    let list = [
        ("id", Data::U64(id)),
        ("pos", Data::Vec3(pos)),
        ("vel", Data::Vec3(vel)),
        ("mass", Data::F64(mass)),
        ("r_acc", Data::F64(r_acc)),
        ("spin", Data::Vec3(spin)),
        ("accreted_mass", Data::F64(accreted_mass)),
        ("formation_time", Data::F64(formation_time)),
        ("acc", Data::Vec3(acc)),
        ("pot", Data::F64(pot)),
    ];
    list.into_iter()
        .map(|(name, d)| (format!("sinks/{name}"), d))
        .collect()
}

fn durations_nanos(t: &StageTimes) -> Vec<u64> {
    let StageTimes {
        tree,
        density,
        force,
        gravity,
        integrate,
    } = t;
    [tree, density, force, gravity, integrate]
        .iter()
        .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
        .collect()
}

fn density_report_fields(d: &DensityReport) -> (Vec<u64>, Vec<f64>) {
    let DensityReport {
        max_iterations,
        mean_iterations,
        unconverged,
        h_limited,
        researches,
        min_neighbours,
        max_neighbours,
        mean_neighbours,
    } = *d;
    (
        vec![
            max_iterations as u64,
            unconverged as u64,
            h_limited as u64,
            researches as u64,
            u64::from(min_neighbours),
            u64::from(max_neighbours),
        ],
        vec![mean_iterations, mean_neighbours],
    )
}

fn records<'c>(ck: &'c Checkpoint<'_>) -> Vec<(String, Data<'c>)> {
    let mut r: Vec<(String, Data<'_>)> = vec![
        ("parameters".into(), Data::Bytes(ck.parameters.as_bytes())),
        (
            "code_version".into(),
            Data::Bytes(ck.code_version.as_bytes()),
        ),
        ("time".into(), Data::OwnedF64(vec![ck.time])),
        ("step".into(), Data::OwnedU64(vec![ck.step])),
        ("radiated".into(), Data::OwnedF64(vec![ck.radiated])),
        ("accreted".into(), Data::OwnedF64(vec![ck.accreted])),
        (
            "boundary".into(),
            Data::OwnedF64(match ck.boundary {
                Boundary::Open => vec![],
                Boundary::Periodic(l) => l.to_vec(),
            }),
        ),
        (
            "timers_ns".into(),
            Data::OwnedU64(durations_nanos(&ck.timers)),
        ),
    ];
    let (du, df) = density_report_fields(&ck.last_density);
    r.push(("density_report/u64".into(), Data::OwnedU64(du)));
    r.push(("density_report/f64".into(), Data::OwnedF64(df)));
    r.push((
        "snapshots/count".into(),
        Data::OwnedU64(vec![ck.snapshot_count]),
    ));
    let (name, time) = match &ck.last_snapshot {
        Some((n, t)) => (n.as_bytes(), vec![*t]),
        None => (&[][..], vec![]),
    };
    r.push(("snapshots/last_name".into(), Data::Bytes(name)));
    r.push(("snapshots/last_time".into(), Data::OwnedF64(time)));
    r.push(("next_output".into(), Data::OwnedF64(vec![ck.next_output])));
    r.push(("wall_seconds".into(), Data::OwnedF64(vec![ck.wall_seconds])));
    let names: Vec<&str> = ck.logs.iter().map(|(n, _)| n.as_str()).collect();
    r.push((
        "logs/names".into(),
        Data::OwnedBytes(names.join("\n").into_bytes()),
    ));
    r.push((
        "logs/lengths".into(),
        Data::OwnedU64(ck.logs.iter().map(|(_, l)| *l).collect()),
    ));
    r.extend(particle_records("gas", &ck.gas));
    r.extend(particle_records("collisionless", &ck.collisionless));
    r.extend(sink_records(&ck.sinks));
    r
}

/// Writes every value through a CRC-32, counting bytes.
struct Hashing<W: Write> {
    inner: W,
    crc: crc32fast::Hasher,
    len: u64,
}

impl<W: Write> Hashing<W> {
    fn put(&mut self, b: &[u8]) -> std::io::Result<()> {
        self.crc.update(b);
        self.len += b.len() as u64;
        self.inner.write_all(b)
    }

    /// Values converted to bytes a block at a time (a call per value would be slow).
    fn put_values<const N: usize>(
        &mut self,
        values: impl Iterator<Item = [u8; N]>,
    ) -> std::io::Result<()> {
        let mut buf = Vec::with_capacity(1 << 16);
        for v in values {
            buf.extend_from_slice(&v);
            if buf.len() >= (1 << 16) - N {
                self.put(&buf)?;
                buf.clear();
            }
        }
        self.put(&buf)
    }
}

fn write_record<W: Write>(w: &mut Hashing<W>, name: &str, data: &Data<'_>) -> std::io::Result<()> {
    let (kind, count) = match data {
        Data::Bytes(b) => (KIND_BYTES, b.len()),
        Data::OwnedBytes(b) => (KIND_BYTES, b.len()),
        Data::F64(v) => (KIND_F64, v.len()),
        Data::OwnedF64(v) => (KIND_F64, v.len()),
        Data::Vec3(v) => (KIND_F64, 3 * v.len()),
        Data::U64(v) => (KIND_U64, v.len()),
        Data::OwnedU64(v) => (KIND_U64, v.len()),
        Data::U32(v) => (KIND_U32, v.len()),
    };
    let name_len = u16::try_from(name.len()).unwrap_or(u16::MAX);
    w.put(&name_len.to_le_bytes())?;
    w.put(&name.as_bytes()[..usize::from(name_len)])?;
    w.put(&[kind])?;
    w.put(&(count as u64).to_le_bytes())?;
    match data {
        Data::Bytes(b) => w.put(b),
        Data::OwnedBytes(b) => w.put(b),
        Data::F64(v) => w.put_values(v.iter().map(|x| x.to_le_bytes())),
        Data::OwnedF64(v) => w.put_values(v.iter().map(|x| x.to_le_bytes())),
        Data::Vec3(v) => w.put_values(v.iter().flatten().map(|x| x.to_le_bytes())),
        Data::U64(v) => w.put_values(v.iter().map(|x| x.to_le_bytes())),
        Data::OwnedU64(v) => w.put_values(v.iter().map(|x| x.to_le_bytes())),
        Data::U32(v) => w.put_values(v.iter().map(|x| x.to_le_bytes())),
    }
}

/// The checkpoint's bytes, written to `out`.
pub fn encode<W: Write>(out: W, ck: &Checkpoint<'_>) -> std::io::Result<W> {
    let mut w = Hashing {
        inner: out,
        crc: crc32fast::Hasher::new(),
        len: 0,
    };
    w.put(MAGIC)?;
    w.put(&FORMAT_VERSION.to_le_bytes())?;
    for (name, data) in records(ck) {
        write_record(&mut w, &name, &data)?;
    }
    w.put(END)?;
    let len = w.len + 8;
    w.put(&len.to_le_bytes())?;
    let crc = w.crc.clone().finalize();
    w.inner.write_all(&crc.to_le_bytes())?;
    Ok(w.inner)
}

/// `<file name>.tmp` beside `path`.
pub fn temp_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".tmp");
    path.with_file_name(name)
}

/// Writes `ck` to `path` atomically: a temporary file in the same folder, synced, renamed
/// over `path`, then the folder synced. On any error the temporary file is removed and an
/// existing checkpoint at `path` is untouched.
pub fn write_checkpoint(path: &Path, ck: &Checkpoint<'_>) -> Result<(), CheckpointError> {
    let tmp = temp_path(path);
    let file = fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .open(&tmp)
        .map_err(|e| err(&tmp, format!("cannot create the temporary file: {e}")))?;
    let result = (|| {
        let w = encode(BufWriter::with_capacity(1 << 20, file), ck)
            .map_err(|e| err(&tmp, format!("cannot write: {e}")))?;
        let file = w
            .into_inner()
            .map_err(|e| err(&tmp, format!("cannot write: {}", e.error())))?;
        file.sync_all()
            .map_err(|e| err(&tmp, format!("cannot sync to disk: {e}")))?;
        drop(file);
        fs::rename(&tmp, path).map_err(|e| {
            err(
                path,
                format!("cannot rename {} over it: {e}", tmp.display()),
            )
        })
    })();
    if let Err(e) = result {
        // Best effort: the write already failed, and that is the error to report.
        let _ = fs::remove_file(&tmp);
        return Err(e);
    }
    sync_parent_dir(path)
}

/// Makes the rename durable.
#[cfg(unix)]
fn sync_parent_dir(path: &Path) -> Result<(), CheckpointError> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|e| err(dir, format!("cannot sync the folder after the rename: {e}")))
}

/// Folders cannot be opened for syncing here; the rename itself is atomic.
#[cfg(not(unix))]
fn sync_parent_dir(_path: &Path) -> Result<(), CheckpointError> {
    Ok(())
}

// ---------------------------------------------------------------------------
// Reading
// ---------------------------------------------------------------------------

/// Reads and checks a checkpoint written by [`write_checkpoint`]. A truncated, corrupt or
/// foreign file is an error naming it; nothing is parsed before the checksum matches.
pub fn read_checkpoint(path: &Path) -> Result<Checkpoint<'static>, CheckpointError> {
    let bytes = fs::read(path).map_err(|e| err(path, format!("cannot read: {e}")))?;
    decode(&bytes).map_err(|what| err(path, what))
}

fn le<const N: usize>(b: &[u8]) -> [u8; N] {
    let mut a = [0; N];
    a.copy_from_slice(&b[..N]);
    a
}

/// Parses the bytes of a checkpoint.
pub fn decode(b: &[u8]) -> Result<Checkpoint<'static>, String> {
    let n = b.len();
    if n < MAGIC.len() || &b[..MAGIC.len()] != MAGIC {
        return Err("not a Jeans checkpoint (it does not start with \"JEANSCKP\")".into());
    }
    if n < FRAME_BYTES {
        return Err(format!("truncated: {n} bytes"));
    }
    let version = u32::from_le_bytes(le(&b[8..12]));
    if !(OLDEST_READABLE_VERSION..=FORMAT_VERSION).contains(&version) {
        return Err(format!(
            "format version {version}; this jeans reads versions {OLDEST_READABLE_VERSION} to {FORMAT_VERSION}"
        ));
    }
    let stored_len = u64::from_le_bytes(le(&b[n - 12..n - 4]));
    if &b[n - 20..n - 12] != END || stored_len != (n - 4) as u64 {
        return Err(format!(
            "truncated or incomplete: {n} bytes and no end marker (was its write cut short?)"
        ));
    }
    let stored_crc = u32::from_le_bytes(le(&b[n - 4..]));
    let crc = crc32fast::hash(&b[..n - 4]);
    if crc != stored_crc {
        return Err(format!(
            "corrupt: CRC-32 {crc:08x} of its contents differs from the stored {stored_crc:08x}"
        ));
    }
    let fields = Fields::parse(&b[12..n - 20])?;
    fields.checkpoint(version)
}

struct Fields<'a> {
    map: HashMap<&'a str, (u8, usize, &'a [u8])>,
}

fn kind_name(kind: u8) -> &'static str {
    match kind {
        KIND_BYTES => "bytes",
        KIND_F64 => "f64",
        KIND_U64 => "u64",
        KIND_U32 => "u32",
        _ => "unknown",
    }
}

impl<'a> Fields<'a> {
    fn parse(mut b: &'a [u8]) -> Result<Self, String> {
        let mut map = HashMap::new();
        let total = b.len();
        let take = |b: &mut &'a [u8], k: usize| -> Result<&'a [u8], String> {
            if b.len() < k {
                return Err(format!(
                    "malformed record at byte {}: {k} bytes needed, {} left",
                    12 + total - b.len(),
                    b.len()
                ));
            }
            let (head, rest) = b.split_at(k);
            *b = rest;
            Ok(head)
        };
        while !b.is_empty() {
            let name_len = usize::from(u16::from_le_bytes(le(take(&mut b, 2)?)));
            let name = std::str::from_utf8(take(&mut b, name_len)?)
                .map_err(|_| "malformed record: a name is not UTF-8".to_string())?;
            let kind = take(&mut b, 1)?[0];
            let size = match kind {
                KIND_BYTES => 1,
                KIND_F64 | KIND_U64 => 8,
                KIND_U32 => 4,
                k => return Err(format!("record {name:?} has unknown kind {k}")),
            };
            let count = u64::from_le_bytes(le(take(&mut b, 8)?));
            let bytes = usize::try_from(count)
                .ok()
                .and_then(|c| c.checked_mul(size))
                .ok_or_else(|| format!("record {name:?}: count {count} is too large"))?;
            let data = take(&mut b, bytes)?;
            if map.insert(name, (kind, bytes / size, data)).is_some() {
                return Err(format!("record {name:?} appears twice"));
            }
        }
        Ok(Fields { map })
    }

    fn raw(&self, name: &str, kind: u8) -> Result<(usize, &'a [u8]), String> {
        let &(k, count, data) = self
            .map
            .get(name)
            .ok_or_else(|| format!("the field {name:?} is missing"))?;
        if k != kind {
            return Err(format!(
                "the field {name:?} holds {} values, expected {}",
                kind_name(k),
                kind_name(kind)
            ));
        }
        Ok((count, data))
    }

    fn counted(&self, name: &str, kind: u8, want: Option<usize>) -> Result<&'a [u8], String> {
        let (count, data) = self.raw(name, kind)?;
        match want {
            Some(w) if w != count => Err(format!(
                "the field {name:?} holds {count} values, expected {w}"
            )),
            _ => Ok(data),
        }
    }

    fn bytes(&self, name: &str) -> Result<&'a [u8], String> {
        self.counted(name, KIND_BYTES, None)
    }

    fn string(&self, name: &str) -> Result<String, String> {
        String::from_utf8(self.bytes(name)?.to_vec())
            .map_err(|_| format!("the field {name:?} is not UTF-8 text"))
    }

    fn f64s(&self, name: &str, want: Option<usize>) -> Result<Vec<f64>, String> {
        let d = self.counted(name, KIND_F64, want)?;
        Ok(d.chunks_exact(8)
            .map(|c| f64::from_le_bytes(le(c)))
            .collect())
    }

    fn vec3s(&self, name: &str, n: usize) -> Result<Vec<[f64; 3]>, String> {
        let v = self.f64s(name, Some(3 * n))?;
        Ok(v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
    }

    fn u64s(&self, name: &str, want: Option<usize>) -> Result<Vec<u64>, String> {
        let d = self.counted(name, KIND_U64, want)?;
        Ok(d.chunks_exact(8)
            .map(|c| u64::from_le_bytes(le(c)))
            .collect())
    }

    fn u32s(&self, name: &str, want: Option<usize>) -> Result<Vec<u32>, String> {
        let d = self.counted(name, KIND_U32, want)?;
        Ok(d.chunks_exact(4)
            .map(|c| u32::from_le_bytes(le(c)))
            .collect())
    }

    fn f64_one(&self, name: &str) -> Result<f64, String> {
        Ok(self.f64s(name, Some(1))?[0])
    }

    fn u64_one(&self, name: &str) -> Result<u64, String> {
        Ok(self.u64s(name, Some(1))?[0])
    }

    fn particles(&self, prefix: &str, version: u32) -> Result<Particles, String> {
        let id = self.u64s(&format!("{prefix}/id"), None)?;
        let n = id.len();
        let f = |name: &str| self.f64s(&format!("{prefix}/{name}"), Some(n));
        let v = |name: &str| self.vec3s(&format!("{prefix}/{name}"), n);
        Ok(Particles {
            id,
            pos: v("pos")?,
            vel: v("vel")?,
            mass: f("mass")?,
            h: f("h")?,
            u: f("u")?,
            acc: v("acc")?,
            du_dt: f("du_dt")?,
            rho: f("rho")?,
            pressure: f("pressure")?,
            sound_speed: f("sound_speed")?,
            omega: f("omega")?,
            div_v: f("div_v")?,
            curl_v: f("curl_v")?,
            v_sig: f("v_sig")?,
            n_neighbours: self.u32s(&format!("{prefix}/n_neighbours"), Some(n))?,
            pot: f("pot")?,
            alpha: if version >= 3 {
                f("alpha")?
            } else {
                vec![0.0; n]
            },
        })
    }

    fn sinks(&self) -> Result<Sinks, String> {
        let id = self.u64s("sinks/id", None)?;
        let n = id.len();
        let f = |name: &str| self.f64s(&format!("sinks/{name}"), Some(n));
        let v = |name: &str| self.vec3s(&format!("sinks/{name}"), n);
        Ok(Sinks {
            id,
            pos: v("pos")?,
            vel: v("vel")?,
            mass: f("mass")?,
            r_acc: f("r_acc")?,
            spin: v("spin")?,
            accreted_mass: f("accreted_mass")?,
            formation_time: f("formation_time")?,
            acc: v("acc")?,
            pot: f("pot")?,
        })
    }

    /// Version 1 predates sinks: none, and nothing accreted.
    fn checkpoint(&self, version: u32) -> Result<Checkpoint<'static>, String> {
        let (sinks, accreted) = if version >= 2 {
            (self.sinks()?, self.f64_one("accreted")?)
        } else {
            (Sinks::default(), 0.0)
        };
        let boundary = match self.f64s("boundary", None)?.as_slice() {
            [] => Boundary::Open,
            &[x, y, z] => Boundary::Periodic([x, y, z]),
            other => {
                return Err(format!(
                    "the field \"boundary\" holds {} values, expected 0 or 3",
                    other.len()
                ))
            }
        };
        let t = self.u64s("timers_ns", Some(5))?;
        let d = Duration::from_nanos;
        let timers = StageTimes {
            tree: d(t[0]),
            density: d(t[1]),
            force: d(t[2]),
            gravity: d(t[3]),
            integrate: d(t[4]),
        };
        let du = self.u64s("density_report/u64", Some(6))?;
        let df = self.f64s("density_report/f64", Some(2))?;
        let us = |x: u64| usize::try_from(x).unwrap_or(usize::MAX);
        let last_density = DensityReport {
            max_iterations: us(du[0]),
            mean_iterations: df[0],
            unconverged: us(du[1]),
            h_limited: us(du[2]),
            researches: us(du[3]),
            min_neighbours: u32::try_from(du[4]).unwrap_or(u32::MAX),
            max_neighbours: u32::try_from(du[5]).unwrap_or(u32::MAX),
            mean_neighbours: df[1],
        };
        let name = self.string("snapshots/last_name")?;
        let last_snapshot = match self.f64s("snapshots/last_time", None)?.as_slice() {
            [] => None,
            &[t] => Some((name, t)),
            _ => return Err("the field \"snapshots/last_time\" holds more than one value".into()),
        };
        let names = self.string("logs/names")?;
        let names: Vec<String> = if names.is_empty() {
            vec![]
        } else {
            names.split('\n').map(String::from).collect()
        };
        let lengths = self.u64s("logs/lengths", Some(names.len()))?;
        Ok(Checkpoint {
            parameters: self.string("parameters")?,
            code_version: self.string("code_version")?,
            time: self.f64_one("time")?,
            step: self.u64_one("step")?,
            radiated: self.f64_one("radiated")?,
            boundary,
            gas: Cow::Owned(self.particles("gas", version)?),
            collisionless: Cow::Owned(self.particles("collisionless", version)?),
            sinks: Cow::Owned(sinks),
            accreted,
            timers,
            last_density,
            snapshot_count: self.u64_one("snapshots/count")?,
            last_snapshot,
            next_output: self.f64_one("next_output")?,
            logs: names.into_iter().zip(lengths).collect(),
            wall_seconds: self.f64_one("wall_seconds")?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct TempDir(PathBuf);

    impl TempDir {
        fn new(tag: &str) -> Self {
            let d = std::env::temp_dir().join(format!(
                "jeans-checkpoint-test-{}-{tag}",
                std::process::id()
            ));
            let _ = fs::remove_dir_all(&d);
            fs::create_dir_all(&d).unwrap();
            TempDir(d)
        }
    }

    impl Drop for TempDir {
        fn drop(&mut self) {
            let _ = fs::remove_dir_all(&self.0);
        }
    }

    /// Every field of every particle distinct, so a swapped or dropped field shows.
    fn particles(n: usize, seed: f64) -> Particles {
        let mut p = Particles::with_len(n);
        let mut x = seed;
        let mut next = || {
            x = (x * 1.618_033_988_749_895 + 0.1).fract() - 0.3;
            x
        };
        for i in 0..n {
            p.id[i] = 1000 + 7 * i as u64;
            p.pos[i] = [next(), next(), next()];
            p.vel[i] = [next(), next(), next()];
            p.acc[i] = [next(), next(), next()];
            for f in [
                &mut p.mass,
                &mut p.h,
                &mut p.u,
                &mut p.du_dt,
                &mut p.rho,
                &mut p.pressure,
                &mut p.sound_speed,
                &mut p.omega,
                &mut p.div_v,
                &mut p.curl_v,
                &mut p.v_sig,
                &mut p.pot,
            ] {
                f[i] = next();
            }
            p.n_neighbours[i] = 40 + i as u32;
            // Apart from the sequence above, which the version-1 file was written from.
            p.alpha[i] = seed + 0.01 * i as f64;
        }
        p
    }

    /// Every field of every sink distinct.
    fn sinks(n: usize, seed: f64) -> Sinks {
        let mut s = Sinks::with_len(n);
        let mut x = seed;
        let mut next = || {
            x = (x * 1.618_033_988_749_895 + 0.1).fract() - 0.3;
            x
        };
        for i in 0..n {
            s.id[i] = 5000 + 3 * i as u64;
            for v in [&mut s.pos, &mut s.vel, &mut s.spin, &mut s.acc] {
                v[i] = [next(), next(), next()];
            }
            for f in [
                &mut s.mass,
                &mut s.r_acc,
                &mut s.accreted_mass,
                &mut s.formation_time,
                &mut s.pot,
            ] {
                f[i] = next();
            }
        }
        s
    }

    fn sample() -> Checkpoint<'static> {
        Checkpoint {
            parameters: "[time]\nt_end = 1.0\n# é\n".into(),
            code_version: "0.1.0".into(),
            time: 0.123_456_789_012_345_67,
            step: 42,
            radiated: 0.125,
            boundary: Boundary::Periodic([2.0, 0.25, 0.25]),
            gas: Cow::Owned(particles(9, 0.3)),
            collisionless: Cow::Owned(particles(4, 0.7)),
            sinks: Cow::Owned(sinks(3, 0.45)),
            accreted: -0.0625,
            timers: StageTimes {
                tree: Duration::from_nanos(1),
                density: Duration::from_nanos(22),
                force: Duration::from_secs(3),
                gravity: Duration::from_millis(4),
                integrate: Duration::from_micros(5),
            },
            last_density: DensityReport {
                max_iterations: 3,
                mean_iterations: 1.25,
                unconverged: 1,
                h_limited: 2,
                researches: 4,
                min_neighbours: 30,
                max_neighbours: 80,
                mean_neighbours: 57.5,
            },
            snapshot_count: 3,
            last_snapshot: Some(("snapshot_0002.hdf5".into(), 0.1)),
            next_output: 0.15,
            logs: vec![("log.csv".into(), 1234), ("log.txt".into(), 99)],
            wall_seconds: 12.5,
        }
    }

    fn bytes_of(ck: &Checkpoint) -> Vec<u8> {
        encode(Vec::new(), ck).unwrap()
    }

    #[test]
    fn round_trip_is_exact_and_deterministic() {
        let ck = sample();
        let b = bytes_of(&ck);
        assert_eq!(decode(&b).unwrap(), ck);
        assert_eq!(bytes_of(&ck), b);
        let mut open = ck.clone();
        open.boundary = Boundary::Open;
        open.collisionless = Cow::Owned(Particles::default());
        open.sinks = Cow::Owned(Sinks::default());
        open.last_snapshot = None;
        open.logs.clear();
        assert_eq!(decode(&bytes_of(&open)).unwrap(), open);
        // Through a file, too.
        let dir = TempDir::new("roundtrip");
        let path = dir.0.join(CHECKPOINT_FILE);
        write_checkpoint(&path, &ck).unwrap();
        assert_eq!(read_checkpoint(&path).unwrap(), ck);
        assert_eq!(fs::read(&path).unwrap(), b);
        assert!(!temp_path(&path).exists());
    }

    /// The sinks come back bit for bit (`PartialEq` on f64 would let -0.0 == 0.0 pass).
    #[test]
    fn sinks_round_trip_bit_for_bit() {
        let mut ck = sample();
        let mut s = sinks(5, 0.9);
        s.pos[0][1] = -0.0;
        s.vel[1][2] = f64::MIN_POSITIVE / 4.0; // subnormal
        s.pot[2] = f64::MAX;
        ck.sinks = Cow::Owned(s);
        let back = decode(&bytes_of(&ck)).unwrap();
        let bits = |s: &Sinks| -> Vec<u64> {
            let mut b: Vec<u64> = s.id.clone();
            for v in [&s.pos, &s.vel, &s.spin, &s.acc] {
                b.extend(v.iter().flatten().map(|x| x.to_bits()));
            }
            for f in [
                &s.mass,
                &s.r_acc,
                &s.accreted_mass,
                &s.formation_time,
                &s.pot,
            ] {
                b.extend(f.iter().map(|x| x.to_bits()));
            }
            b
        };
        assert_eq!(bits(&back.sinks), bits(&ck.sinks));
        assert_eq!(back.sinks.len(), 5);
        assert_eq!(back.accreted.to_bits(), ck.accreted.to_bits());
        assert_eq!(back, ck);
    }

    /// `tests/data/checkpoint_v1.jeans` is `sample()` without sinks as the format-1 writer
    /// (4fb4ef6) wrote it: it still reads, with no sinks and nothing accreted.
    #[test]
    fn version_1_checkpoint_still_reads() {
        let v1 = include_bytes!("../tests/data/checkpoint_v1.jeans");
        assert_eq!(u32::from_le_bytes(le(&v1[8..12])), 1);
        let ck = decode(v1).unwrap();
        let mut want = sample();
        want.sinks = Cow::Owned(Sinks::default());
        want.accreted = 0.0;
        // Before version 3, no alpha: the constant alpha's zeros.
        for p in [&mut want.gas, &mut want.collisionless] {
            let n = p.len();
            p.to_mut().alpha = vec![0.0; n];
        }
        assert_eq!(ck, want);
        // A later version is refused by name.
        let mut future = bytes_of(&sample());
        future[8..12].copy_from_slice(&(FORMAT_VERSION + 1).to_le_bytes());
        let n = future.len();
        let crc = crc32fast::hash(&future[..n - 4]);
        future[n - 4..].copy_from_slice(&crc.to_le_bytes());
        let e = decode(&future).unwrap_err();
        assert!(
            e.contains("format version 4") && e.contains("versions 1 to 3"),
            "{e}"
        );
    }

    /// Every prefix of the file is refused with a message; none panics or parses.
    #[test]
    fn every_truncation_is_an_error() {
        let b = bytes_of(&sample());
        for n in 0..b.len() {
            let e = decode(&b[..n]).unwrap_err();
            assert!(
                e.contains("truncated") || e.contains("not a Jeans checkpoint"),
                "{n}: {e}"
            );
        }
        let dir = TempDir::new("truncated");
        let path = dir.0.join(CHECKPOINT_FILE);
        fs::write(&path, &b[..b.len() / 2]).unwrap();
        let e = read_checkpoint(&path).unwrap_err().to_string();
        assert!(
            e.contains(CHECKPOINT_FILE) && e.contains("truncated"),
            "{e}"
        );
        let e = read_checkpoint(&dir.0.join("missing"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing") && e.contains("cannot read"), "{e}");
    }

    /// A flipped bit anywhere is caught (CRC-32 detects every single-bit error).
    #[test]
    fn every_bit_flip_is_an_error() {
        let b = bytes_of(&sample());
        for i in 0..b.len() {
            let mut c = b.clone();
            c[i] ^= 1 << (i % 8);
            assert!(decode(&c).is_err(), "flip at byte {i} went unnoticed");
        }
    }

    #[test]
    fn failed_writes_leave_the_old_checkpoint_intact() {
        let dir = TempDir::new("failed");
        let path = dir.0.join(CHECKPOINT_FILE);
        let old = sample();
        write_checkpoint(&path, &old).unwrap();
        let before = fs::read(&path).unwrap();
        let mut new = old.clone();
        new.step = 43;
        // The temporary file cannot be created: a folder sits at its name.
        fs::create_dir(temp_path(&path)).unwrap();
        fs::write(temp_path(&path).join("x"), b"x").unwrap();
        let e = write_checkpoint(&path, &new).unwrap_err().to_string();
        assert!(e.contains("checkpoint.jeans.tmp"), "{e}");
        assert_eq!(fs::read(&path).unwrap(), before);
        fs::remove_dir_all(temp_path(&path)).unwrap();
        // The disk fills up while writing: the temporary file is a link to /dev/full.
        #[cfg(target_os = "linux")]
        if Path::new("/dev/full").exists() {
            std::os::unix::fs::symlink("/dev/full", temp_path(&path)).unwrap();
            let e = write_checkpoint(&path, &new).unwrap_err().to_string();
            assert!(e.contains("cannot write"), "{e}");
            assert!(fs::symlink_metadata(temp_path(&path)).is_err());
            assert_eq!(fs::read(&path).unwrap(), before);
        }
        // The rename fails: a non-empty folder sits at the target.
        let other = dir.0.join("other");
        fs::create_dir(&other).unwrap();
        fs::write(other.join("keep"), b"k").unwrap();
        assert!(write_checkpoint(&other, &new).is_err());
        assert!(!temp_path(&other).exists());
        assert_eq!(read_checkpoint(&path).unwrap(), old);
        write_checkpoint(&path, &new).unwrap();
        assert_eq!(read_checkpoint(&path).unwrap(), new);
    }
}
