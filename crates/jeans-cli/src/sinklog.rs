//! `sinks.csv`: one row per sink at each row of `log.csv` that has sinks, and between them
//! (individual time steps: the sinks step on the finest bin, so they are synchronised at every
//! tick) at ticks at least [`ROWS_PER_SNAPSHOT`]th of a snapshot interval apart, so that
//! the accretion history is resolved when a cycle spans a whole snapshot interval. Columns:
//! time, ID, mass, position, velocity, spin, accreted mass, formation time, and the accretion
//! rate since the sink's previous row, exact to the last bit (`{:e}`) so that a resumed run,
//! which reads the last rows back, writes the same file as one that never stopped.

use jeans::sinks::Sinks;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

pub const SINKS_CSV: &str = "sinks.csv";

/// Rows (at most, between `log.csv`'s rows) per snapshot interval.
pub const ROWS_PER_SNAPSHOT: f64 = 50.0;

const HEADER: &str =
    "time,id,mass,x,y,z,vx,vy,vz,spin_x,spin_y,spin_z,accreted_mass,formation_time,accretion_rate";

pub struct SinkCsv {
    file: BufWriter<File>,
    pub path: PathBuf,
    /// Each sink's time and mass at its last row.
    last: BTreeMap<u64, (f64, f64)>,
}

impl SinkCsv {
    pub fn create(dir: &Path) -> Result<SinkCsv, String> {
        let path = dir.join(SINKS_CSV);
        let mut file = File::create(&path)
            .map(BufWriter::new)
            .map_err(|e| format!("cannot create {}: {e}", path.display()))?;
        writeln!(file, "{HEADER}").map_err(|e| format!("cannot write {}: {e}", path.display()))?;
        Ok(SinkCsv {
            file,
            path,
            last: BTreeMap::new(),
        })
    }

    /// The file of a resumed run, already cut back to its checkpoint length: its rows give
    /// each sink's last time and mass.
    pub fn resume(file: BufWriter<File>, path: PathBuf) -> Result<SinkCsv, String> {
        let text = std::fs::read_to_string(&path)
            .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        let mut last = BTreeMap::new();
        for (n, line) in text.lines().enumerate().skip(1) {
            let f: Vec<&str> = line.split(',').collect();
            let parsed = (f.len() == 15)
                .then(|| {
                    Some((
                        f[1].parse::<u64>().ok()?,
                        f[0].parse().ok()?,
                        f[2].parse().ok()?,
                    ))
                })
                .flatten();
            let (id, t, m) = parsed.ok_or_else(|| {
                format!(
                    "{}:{}: not a sinks.csv row: {line:?}",
                    path.display(),
                    n + 1
                )
            })?;
            last.insert(id, (t, m));
        }
        Ok(SinkCsv { file, path, last })
    }

    /// The time of the latest row (None before the first).
    pub fn last_time(&self) -> Option<f64> {
        self.last.values().map(|&(t, _)| t).reduce(f64::max)
    }

    /// A row per sink at `time`, in ID order.
    pub fn write(&mut self, time: f64, s: &Sinks) -> Result<(), String> {
        let mut order: Vec<usize> = (0..s.len()).collect();
        order.sort_by_key(|&i| s.id[i]);
        for i in order {
            let (x, v, sp) = (s.pos[i], s.vel[i], s.spin[i]);
            let rate = match self.last.get(&s.id[i]) {
                Some(&(t0, m0)) if time > t0 => (s.mass[i] - m0) / (time - t0),
                _ => 0.0,
            };
            writeln!(
                self.file,
                "{:e},{},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e}",
                time,
                s.id[i],
                s.mass[i],
                x[0],
                x[1],
                x[2],
                v[0],
                v[1],
                v[2],
                sp[0],
                sp[1],
                sp[2],
                s.accreted_mass[i],
                s.formation_time[i],
                rate
            )
            .map_err(|e| format!("cannot write {}: {e}", self.path.display()))?;
            self.last.insert(s.id[i], (time, s.mass[i]));
        }
        self.flush()
    }

    pub fn flush(&mut self) -> Result<(), String> {
        self.file
            .flush()
            .map_err(|e| format!("cannot write {}: {e}", self.path.display()))
    }

    pub fn file(&self) -> &File {
        self.file.get_ref()
    }
}
