//! `jeans plot sinks.csv`: the sinks (stars) of a run from the `sinks.csv` that `jeans run`
//! writes beside `log.csv`: each sink's mass and the total against time, the accretion rates,
//! the number of sinks, and the mass function of the sinks present at the last time.
//! Physical units come from `used_parameters.toml` beside the file (as for `log.csv`).

use crate::chart::{self, Bars, Line, Panel};
use crate::plot::{COLOURS, MORE_COLOURS};
use crate::raster::{self, Canvas, Rgb};
use std::collections::BTreeMap;
use std::path::Path;

/// Columns the sink plot needs, by header name.
pub const NEEDED: [&str; 4] = ["time", "id", "mass", "accretion_rate"];

/// Whether a CSV is a sinks.csv: its file name, or a header with `id` and `mass`.
pub fn is_sinks_csv(path: &Path, text: &str) -> bool {
    let named = path.file_name().and_then(|n| n.to_str()) == Some("sinks.csv");
    let header = text.lines().find(|l| !l.trim().is_empty()).unwrap_or("");
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    named || (cols.contains(&"id") && cols.contains(&"mass") && !cols.contains(&"kinetic"))
}

/// One sink's rows: (time, mass, accretion rate), in file order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SinkTrack {
    pub time: Vec<f64>,
    pub mass: Vec<f64>,
    pub rate: Vec<f64>,
}

/// The sinks of a run, by ID.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SinkHistory {
    pub sinks: BTreeMap<u64, SinkTrack>,
}

impl SinkHistory {
    /// Times at which any sink has a row, sorted and distinct.
    pub fn times(&self) -> Vec<f64> {
        let mut t: Vec<f64> = self.sinks.values().flat_map(|s| s.time.clone()).collect();
        t.sort_by(f64::total_cmp);
        t.dedup();
        t
    }

    /// Sum over the sinks with a row at each of [`Self::times`] of `pick(track, row)`.
    fn total(&self, pick: impl Fn(&SinkTrack, usize) -> f64) -> Vec<(f64, f64)> {
        let times = self.times();
        let mut sum = vec![0.0; times.len()];
        for s in self.sinks.values() {
            for (k, t) in s.time.iter().enumerate() {
                if let Ok(i) = times.binary_search_by(|x| x.total_cmp(t)) {
                    sum[i] += pick(s, k);
                }
            }
        }
        times.into_iter().zip(sum).collect()
    }

    /// Masses of the sinks that have a row at the last time (merged sinks are gone).
    pub fn final_masses(&self) -> Vec<f64> {
        let Some(&last) = self.times().last() else {
            return vec![];
        };
        self.sinks
            .values()
            .filter(|s| s.time.last() == Some(&last))
            .filter_map(|s| s.mass.last().copied())
            .collect()
    }
}

/// Parses sinks.csv text; `name` is the file named in errors (line, column number and name).
pub fn parse_sinks(text: &str, name: &str) -> Result<SinkHistory, String> {
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let Some((h, header)) = lines.next() else {
        return Err(format!(
            "{name}: empty file: expected a header line naming the columns {}",
            NEEDED.join(",")
        ));
    };
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    let mut index = [0usize; 4];
    for (k, want) in NEEDED.iter().enumerate() {
        index[k] = cols.iter().position(|c| c == want).ok_or_else(|| {
            format!(
                "{name}:{}: the header has no column {want:?} (found: {})",
                h + 1,
                header.trim()
            )
        })?;
    }
    let mut out = SinkHistory::default();
    for (i, line) in lines {
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        if f.len() != cols.len() {
            return Err(format!(
                "{name}:{}: {} fields, the header has {}",
                i + 1,
                f.len(),
                cols.len()
            ));
        }
        let bad = |k: usize| {
            format!(
                "{name}:{}: column {} ({}): {:?} is not a {}",
                i + 1,
                index[k] + 1,
                NEEDED[k],
                f[index[k]],
                if k == 1 { "sink ID" } else { "finite number" }
            )
        };
        let num = |k: usize| {
            f[index[k]]
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| bad(k))
        };
        let id: u64 = f[index[1]].parse().map_err(|_| bad(1))?;
        let (t, m, r) = (num(0)?, num(2)?, num(3)?);
        let s = out.sinks.entry(id).or_default();
        s.time.push(t);
        s.mass.push(m);
        s.rate.push(r);
    }
    if out.sinks.is_empty() {
        return Err(format!("{name}: no data rows after the header"));
    }
    Ok(out)
}

/// Display units: (mass name, mass per code mass, time name, time per code time).
pub struct Shown {
    pub mass: String,
    pub mass_factor: f64,
    pub time: String,
    pub time_factor: f64,
}

impl Shown {
    pub fn code() -> Shown {
        Shown {
            mass: "code units".into(),
            mass_factor: 1.0,
            time: "code units".into(),
            time_factor: 1.0,
        }
    }

    /// The run's units: masses in the mass unit's name (Msun for "10 Msun"), else grams;
    /// times as `jeans plot log.csv` shows them.
    pub fn of(u: &jeans::units::Units) -> Shown {
        let (mass, mcgs) = jeans::units::label_unit(&u.mass_name).unwrap_or(("g".into(), 1.0));
        let (time, tcgs) = u.time_display();
        Shown {
            mass,
            mass_factor: u.mass_cgs / mcgs,
            time,
            time_factor: u.time_cgs / tcgs,
        }
    }

    fn rate_unit(&self) -> String {
        if self.mass == "code units" {
            "code units".into()
        } else {
            format!("{} / {}", self.mass, self.time)
        }
    }
}

/// Figure size (2 x 2 panels).
pub fn figure_size() -> (usize, usize) {
    (1200, 820)
}

/// Sinks listed by name in a legend; the rest are counted in a note.
const NAMED: usize = 8;

fn colour(k: usize) -> Rgb {
    // tab10 without red, kept for the total.
    let c = [
        COLOURS[0],
        COLOURS[1],
        COLOURS[2],
        MORE_COLOURS[0],
        MORE_COLOURS[1],
        MORE_COLOURS[2],
        MORE_COLOURS[3],
        [188, 189, 34],
        [23, 190, 207],
    ];
    c[k % c.len()]
}

/// Log-mass bins of 1/4 decade holding `masses` (positive ones): (edges, counts).
pub fn mass_function(masses: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let logs: Vec<f64> = masses
        .iter()
        .filter(|m| **m > 0.0)
        .map(|m| m.log10())
        .collect();
    if logs.is_empty() {
        return (vec![], vec![]);
    }
    let per_decade = 4.0;
    let lo = (logs.iter().copied().fold(f64::INFINITY, f64::min) * per_decade).floor();
    let hi = (logs.iter().copied().fold(f64::NEG_INFINITY, f64::max) * per_decade).floor() + 1.0;
    let n = (hi - lo) as usize;
    let edges: Vec<f64> = (0..=n)
        .map(|k| 10f64.powf((lo + k as f64) / per_decade))
        .collect();
    let mut counts = vec![0.0; n];
    for l in logs {
        let k = ((l * per_decade).floor() - lo) as usize;
        counts[k.min(n - 1)] += 1.0;
    }
    (edges, counts)
}

/// The four panels: masses, accretion rates, number of sinks, mass function.
pub fn figure(h: &SinkHistory, title: &str, u: &Shown) -> Result<Canvas, String> {
    let (w, hh) = figure_size();
    let tf = u.time_factor;
    let mf = u.mass_factor;
    let note = (h.sinks.len() > NAMED).then(|| format!("... and {} more", h.sinks.len() - NAMED));
    let per_sink = |value: &dyn Fn(&SinkTrack, usize) -> f64| -> Vec<Line> {
        h.sinks
            .iter()
            .enumerate()
            .map(|(k, (id, s))| Line {
                // Past NAMED the lines keep their colour; the legend stops.
                name: if k < NAMED {
                    format!("sink {id}")
                } else {
                    String::new()
                },
                colour: colour(k),
                points: (0..s.time.len())
                    .map(|i| (s.time[i] * tf, value(s, i)))
                    .collect(),
                width: 1.5,
                dots: s.time.len() < 3,
            })
            .collect()
    };
    let total = |pick: &dyn Fn(&SinkTrack, usize) -> f64, scale: f64| Line {
        name: "total".into(),
        colour: COLOURS[3],
        points: h
            .total(pick)
            .into_iter()
            .map(|(t, v)| (t * tf, v * scale))
            .collect(),
        width: 2.5,
        dots: false,
    };
    let named = |mut lines: Vec<Line>| {
        // Keep the legend to the named sinks and the total.
        lines.sort_by_key(|l| l.name.is_empty());
        lines
    };
    let spans_decades = |lines: &[Line]| {
        let pos = lines
            .iter()
            .flat_map(|l| l.points.iter().map(|p| p.1))
            .filter(|v| *v > 0.0);
        let (lo, hi) = pos.fold((f64::INFINITY, 0.0f64), |(a, b), v| (a.min(v), b.max(v)));
        hi > 30.0 * lo
    };
    let mut masses = per_sink(&|s, i| s.mass[i] * mf);
    masses.push(total(&|s, i| s.mass[i], mf));
    let rate_f = mf / tf;
    let mut rates = per_sink(&|s, i| s.rate[i] * rate_f);
    rates.push(total(&|s, i| s.rate[i], rate_f));
    let time_label = format!("time [{}]", u.time);
    let count = Line {
        name: "sinks".into(),
        colour: COLOURS[0],
        points: h
            .total(|_: &SinkTrack, _| 1.0)
            .into_iter()
            .map(|(t, n)| (t * tf, n))
            .collect(),
        width: 2.0,
        dots: false,
    };
    let finals: Vec<f64> = h.final_masses().iter().map(|m| m * mf).collect();
    let (edges, counts) = mass_function(&finals);
    let last = h.times().last().copied().unwrap_or(0.0) * tf;
    let log_masses = spans_decades(&masses);
    let log_rates = spans_decades(&rates);
    let panels = [
        Panel {
            title: "sink masses".into(),
            xlabel: time_label.clone(),
            ylabel: format!("mass [{}]", u.mass),
            lines: named(masses),
            log_y: log_masses,
            note: note.clone(),
            ..Default::default()
        },
        Panel {
            title: "accretion rate".into(),
            xlabel: time_label.clone(),
            ylabel: format!("dM/dt [{}]", u.rate_unit()),
            lines: named(rates),
            log_y: log_rates,
            note,
            ..Default::default()
        },
        Panel {
            title: "number of sinks".into(),
            xlabel: time_label,
            ylabel: "sinks".into(),
            lines: vec![count],
            ..Default::default()
        },
        Panel {
            title: format!(
                "mass function at t = {} {}",
                raster::format_number(last),
                if u.time == "code units" { "" } else { &u.time }
            ),
            xlabel: format!("sink mass [{}]", u.mass),
            ylabel: "sinks per 1/4 dex".into(),
            bars: Some(Bars {
                name: format!("{} sinks", finals.len()),
                colour: COLOURS[0],
                edges,
                heights: counts,
            }),
            log_x: true,
            ..Default::default()
        },
    ];
    chart::figure(w as u32, hh as u32, title, &panels, 2)
}

/// Reads a sinks.csv `text` (from `path`), draws the figure and writes it to `output`.
pub fn plot_sinks(path: &Path, text: &str, output: &Path) -> Result<(), String> {
    let h = parse_sinks(text, &path.display().to_string())?;
    let units = path
        .parent()
        .map(|d| d.join("used_parameters.toml"))
        .and_then(|p| crate::params::RunParams::from_file(&p).ok())
        .and_then(|p| p.physical_units());
    let shown = units.as_ref().map(Shown::of).unwrap_or_else(Shown::code);
    let finals = h.final_masses();
    let title = format!(
        "sinks of {} ({} sinks formed, {} at the end holding {} {})",
        path.display(),
        h.sinks.len(),
        finals.len(),
        raster::format_number(finals.iter().sum::<f64>() * shown.mass_factor),
        shown.mass
    );
    figure(&h, &title, &shown)?.write_png(output)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three sinks: 1 forms at t = 0 and grows, 2 at t = 1, 3 at t = 1 and merges into 1
    /// after t = 2 (no row at t = 3).
    const CSV: &str = "time,id,mass,x,y,z,vx,vy,vz,spin_x,spin_y,spin_z,accreted_mass,formation_time,accretion_rate\n\
        0e0,1,1e-2,0,0,0,0,0,0,0,0,0,0,0,0\n\
        1e0,1,2e-2,0,0,0,0,0,0,0,0,0,1e-2,0,1e-2\n\
        1e0,2,1e-3,0,0,0,0,0,0,0,0,0,0,1,0\n\
        1e0,3,5e-3,0,0,0,0,0,0,0,0,0,0,1,0\n\
        2e0,1,4e-2,0,0,0,0,0,0,0,0,0,3e-2,0,2e-2\n\
        2e0,2,2e-3,0,0,0,0,0,0,0,0,0,1e-3,1,1e-3\n\
        2e0,3,6e-3,0,0,0,0,0,0,0,0,0,1e-3,1,1e-3\n\
        3e0,1,5e-2,0,0,0,0,0,0,0,0,0,4e-2,0,1e-2\n\
        3e0,2,4e-3,0,0,0,0,0,0,0,0,0,3e-3,1,2e-3\n";

    #[test]
    fn parses_tracks_totals_and_final_masses() {
        let h = parse_sinks(CSV, "sinks.csv").unwrap();
        assert_eq!(h.sinks.len(), 3);
        assert_eq!(h.sinks[&1].mass, vec![1e-2, 2e-2, 4e-2, 5e-2]);
        assert_eq!(h.times(), vec![0.0, 1.0, 2.0, 3.0]);
        let tot = h.total(|s, i| s.mass[i]);
        assert!((tot[2].1 - (4e-2 + 2e-3 + 6e-3)).abs() < 1e-15);
        let mut f = h.final_masses();
        f.sort_by(f64::total_cmp);
        assert_eq!(f, vec![4e-3, 5e-2]);
        // 4e-3 (log -2.40) and 5e-2 (log -1.30): bins of 1/4 dex from 10^-2.5.
        let (edges, counts) = mass_function(&f);
        assert!((edges[0].log10() + 2.5).abs() < 1e-12);
        assert_eq!(counts.iter().sum::<f64>(), 2.0);
        assert_eq!(counts.len(), 5);
        assert_eq!((counts[0], counts[4]), (1.0, 1.0));
        assert!(is_sinks_csv(Path::new("x.csv"), CSV));
        assert!(!is_sinks_csv(
            Path::new("log.csv"),
            "step,time,kinetic,id,mass\n"
        ));
    }

    /// The figure has its size, a line per sink in its colour and the total in red, and the
    /// bars of the mass function.
    #[test]
    fn figure_draws_each_sink_and_the_total() {
        let h = parse_sinks(CSV, "sinks.csv").unwrap();
        let c = figure(&h, "t", &Shown::code()).unwrap();
        assert_eq!((c.width, c.height), figure_size());
        for k in 0..3 {
            let near = c
                .pixels
                .iter()
                .filter(|p| chart::colour_distance(**p, colour(k)) < 30)
                .count();
            assert!(near > 150, "sink {k}: {near}");
        }
        let red = c
            .pixels
            .iter()
            .filter(|p| chart::colour_distance(**p, COLOURS[3]) < 30)
            .count();
        assert!(red > 400, "total: {red}");
    }

    #[test]
    fn bad_sinks_csv_names_file_line_and_column() {
        let e = parse_sinks("time,id,mass\n0,1,1\n", "run/sinks.csv").unwrap_err();
        assert!(
            e.contains("run/sinks.csv:1: the header has no column \"accretion_rate\""),
            "{e}"
        );
        let bad = CSV.replace("2e0,2,2e-3", "2e0,two,2e-3");
        let e = parse_sinks(&bad, "sinks.csv").unwrap_err();
        assert!(e.contains("sinks.csv:7: column 2 (id): \"two\""), "{e}");
        let bad = CSV.replace("2e0,2,2e-3", "2e0,2,nan");
        let e = parse_sinks(&bad, "sinks.csv").unwrap_err();
        assert!(e.contains("sinks.csv:7: column 3 (mass)"), "{e}");
        let header = CSV.lines().next().unwrap();
        assert!(parse_sinks(header, "s.csv")
            .unwrap_err()
            .contains("no data rows"));
        assert!(parse_sinks("", "s.csv").unwrap_err().contains("empty file"));
    }
}
