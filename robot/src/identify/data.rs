//! Identification data: what a rig's sensors measured during one experiment, with the inputs
//! that drove it, read from and written to a documented CSV.
//!
//! # The CSV
//!
//! Comment lines start with `#` and come first; `# key = value` lines are metadata:
//! `experiment` (its name), `dt_s` (the sampling period), `seed`, and, where the rig is
//! emulated, `true.<plant key> = value` for every parameter of the plant file at t = 0 and
//! `drift = <key> <from_s> <to_s> <shape> <end value>` for every drift. Two keys describe the
//! protocol and change how the data are replayed: `start = rest` (the rig stood at rest in the
//! balance of its supply when the run began: the replay starts from the model's rest state)
//! and `supply = held` (one supply setting throughout: the replay's supply is the mean of its
//! readings); `teleop-robot experiment` writes both. Then one header line and one row per
//! sample:
//!
//! | column | unit | what |
//! |---|---|---|
//! | `t_s` | s | sample time, strictly increasing, one sampling period apart |
//! | `u_v` | V | valve command the controller wrote at this sample (the plant file's `[drive]` takes it to the valve: D/A steps, delay, slew) |
//! | `ps_pa` | Pa | supply pressure (measured) |
//! | `pt_pa` | Pa | tank pressure |
//! | `load_kg` | kg | mass carried on the slider (optional column; 0 when absent) |
//! | `x_m` | m | piston position (measured) |
//! | `p1_pa`, `p2_pa` | Pa | chamber pressures (measured) |
//! | `us_v` | V | spool position signal (measured) |
//! | `force_n` | N | contact force sensor (optional column) |
//!
//! Row k holds the sensors read at `t_s` and the command applied from there to row k + 1, as
//! the 1 kHz loop does. Extra columns are ignored. A robot station's recording reads through
//! [`super::recording`] (one experiment per run of consecutive ticks), and `export` writes
//! those runs in this format.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The format version written in the first comment line.
pub const FORMAT_VERSION: u32 = 1;

/// The columns every file must have, in the order they are written.
pub const REQUIRED_COLUMNS: [&str; 8] = [
    "t_s", "u_v", "ps_pa", "pt_pa", "x_m", "p1_pa", "p2_pa", "us_v",
];

/// One experiment's measured samples and inputs (SI units, one entry per sample).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ExperimentData {
    /// The experiment's name (`steps`, …), or the file's stem.
    pub name: String,
    /// Where it was read from (empty when built in memory).
    pub path: PathBuf,
    /// Sampling period \[s\].
    pub dt_s: f64,
    /// Sample times \[s\].
    pub t_s: Vec<f64>,
    /// Valve command \[V\].
    pub u_v: Vec<f64>,
    /// Supply pressure \[Pa\].
    pub ps_pa: Vec<f64>,
    /// Tank pressure \[Pa\].
    pub pt_pa: Vec<f64>,
    /// Load on the slider \[kg\].
    pub load_kg: Vec<f64>,
    /// Measured position \[m\].
    pub x_m: Vec<f64>,
    /// Measured chamber 1 pressure \[Pa\].
    pub p1_pa: Vec<f64>,
    /// Measured chamber 2 pressure \[Pa\].
    pub p2_pa: Vec<f64>,
    /// Measured spool signal \[V\].
    pub us_v: Vec<f64>,
    /// Measured contact force \[N\] (zeros when the file has no such column).
    pub force_n: Vec<f64>,
    /// Metadata from the `# key = value` lines (written sorted by key).
    pub meta: BTreeMap<String, String>,
    /// The model state at the first sample when it is known (a window cut from operation,
    /// started from the station's state observer), in `hydraulics::model::ix` order; `None`
    /// (files): the replay estimates it from the first samples.
    pub initial_state: Option<[f64; 7]>,
    /// The commands written before the first sample, oldest first \[V\] (a window cut from
    /// operation: the last [`MAX_DELAY_TICKS`](crate::hydraulics::drive::MAX_DELAY_TICKS)
    /// of them, still on their way to the valve at its start; empty for a file, which starts
    /// with nothing pending).
    pub u_before_v: Vec<f64>,
}

impl ExperimentData {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.t_s.len()
    }

    /// Whether there are no samples.
    pub fn is_empty(&self) -> bool {
        self.t_s.is_empty()
    }

    /// Length of the record \[s\].
    pub fn duration_s(&self) -> f64 {
        self.len() as f64 * self.dt_s
    }

    /// The rig's true parameters written in the header (`true.<key>`), if it was emulated.
    pub fn truth(&self) -> BTreeMap<String, f64> {
        self.meta
            .iter()
            .filter_map(|(k, v)| Some((k.strip_prefix("true.")?.to_owned(), v.parse().ok()?)))
            .collect()
    }

    /// Appends one sample.
    pub fn push(&mut self, s: Sample) {
        self.t_s.push(s.t_s);
        self.u_v.push(s.u_v);
        self.ps_pa.push(s.ps_pa);
        self.pt_pa.push(s.pt_pa);
        self.load_kg.push(s.load_kg);
        self.x_m.push(s.x_m);
        self.p1_pa.push(s.p1_pa);
        self.p2_pa.push(s.p2_pa);
        self.us_v.push(s.us_v);
        self.force_n.push(s.force_n);
    }

    /// The CSV text (metadata, header, rows). Numbers are written with enough digits to read
    /// back the same `f64`.
    pub fn to_csv(&self) -> String {
        let mut out = String::with_capacity(self.len() * 120 + 4096);
        let _ = writeln!(
            out,
            "# teleop-robot identification data, format {FORMAT_VERSION}"
        );
        for (k, v) in &self.meta {
            let _ = writeln!(out, "# {k} = {v}");
        }
        let _ = writeln!(
            out,
            "t_s,u_v,ps_pa,pt_pa,load_kg,x_m,p1_pa,p2_pa,us_v,force_n"
        );
        for i in 0..self.len() {
            let _ = writeln!(
                out,
                "{},{},{},{},{},{},{},{},{},{}",
                self.t_s[i],
                self.u_v[i],
                self.ps_pa[i],
                self.pt_pa[i],
                self.load_kg[i],
                self.x_m[i],
                self.p1_pa[i],
                self.p2_pa[i],
                self.us_v[i],
                self.force_n[i]
            );
        }
        out
    }
}

/// One row of an experiment.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sample {
    /// \[s\]
    pub t_s: f64,
    /// \[V\]
    pub u_v: f64,
    /// \[Pa\]
    pub ps_pa: f64,
    /// \[Pa\]
    pub pt_pa: f64,
    /// \[kg\]
    pub load_kg: f64,
    /// \[m\]
    pub x_m: f64,
    /// \[Pa\]
    pub p1_pa: f64,
    /// \[Pa\]
    pub p2_pa: f64,
    /// \[V\]
    pub us_v: f64,
    /// \[N\]
    pub force_n: f64,
}

/// Why a data file was refused, with the place named: file, row (1-based line number in the
/// file) and column where they apply.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// A robot station's recording could not be used.
    #[error("{path}: {reason}")]
    Recording {
        /// The recording.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// The file could not be read.
    #[error("{path}: cannot read: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// No header line.
    #[error("{path}: no header line (expected the columns {expected})")]
    NoHeader {
        /// The file.
        path: PathBuf,
        /// The required columns.
        expected: String,
    },
    /// A required column is missing.
    #[error("{path}: line {line}: column `{column}` is missing (required: {expected})")]
    MissingColumn {
        /// The file.
        path: PathBuf,
        /// The header's line number.
        line: usize,
        /// The missing column.
        column: String,
        /// The required columns.
        expected: String,
    },
    /// A value is not a finite number.
    #[error("{path}: line {line}, column `{column}`: {reason}")]
    BadValue {
        /// The file.
        path: PathBuf,
        /// The line number.
        line: usize,
        /// The column.
        column: String,
        /// What is wrong.
        reason: String,
    },
    /// A row has a different number of fields than the header.
    #[error("{path}: line {line}: {got} fields, the header has {want}")]
    Ragged {
        /// The file.
        path: PathBuf,
        /// The line number.
        line: usize,
        /// Fields in the row.
        got: usize,
        /// Fields in the header.
        want: usize,
    },
    /// Time does not increase by the sampling period.
    #[error("{path}: line {line}, column `t_s`: {reason}")]
    Time {
        /// The file.
        path: PathBuf,
        /// The line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// Too few samples.
    #[error("{path}: {got_s:.3} s of data ({rows} rows); at least {min_s} s are needed")]
    TooShort {
        /// The file.
        path: PathBuf,
        /// Rows read.
        rows: usize,
        /// Length read \[s\].
        got_s: f64,
        /// Length needed \[s\].
        min_s: f64,
    },
}

/// What a file must satisfy to be used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DataRules {
    /// The sampling period every row must keep \[s\].
    pub dt_s: f64,
    /// Relative tolerance on each step of `t_s` (timestamps written in decimal round).
    pub dt_tolerance: f64,
    /// Shortest usable record \[s\].
    pub min_duration_s: f64,
}

impl Default for DataRules {
    fn default() -> Self {
        Self {
            dt_s: 1e-3,
            dt_tolerance: 0.01,
            min_duration_s: 1.0,
        }
    }
}

/// Reads and checks one data file.
pub fn read_csv(path: &Path, rules: &DataRules) -> Result<ExperimentData, DataError> {
    let text = std::fs::read_to_string(path).map_err(|source| DataError::Read {
        path: path.to_owned(),
        source,
    })?;
    parse_csv(&text, path, rules)
}

/// Parses and checks the text of one data file; `path` names it in errors.
pub fn parse_csv(text: &str, path: &Path, rules: &DataRules) -> Result<ExperimentData, DataError> {
    let p = || path.to_owned();
    let mut d = ExperimentData {
        name: path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default(),
        path: path.to_owned(),
        dt_s: rules.dt_s,
        ..ExperimentData::default()
    };
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l));
    let (header_line, header) = read_header(&mut lines, &mut d.meta, path)?;
    if let Some(name) = d.meta.get("experiment") {
        d.name = name.clone();
    }
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    let columns = Columns::find(&cols, header_line, path)?;
    let mut fields: Vec<&str> = Vec::with_capacity(cols.len());
    for (n, l) in lines {
        let l = l.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        fields.clear();
        fields.extend(l.split(',').map(str::trim));
        if fields.len() != cols.len() {
            return Err(DataError::Ragged {
                path: p(),
                line: n,
                got: fields.len(),
                want: cols.len(),
            });
        }
        let s = columns.sample(&fields, &cols, n, path)?;
        if let Some(&prev) = d.t_s.last() {
            check_step(prev, s.t_s, rules, n, path)?;
        }
        d.push(s);
    }
    if d.duration_s() < rules.min_duration_s {
        return Err(DataError::TooShort {
            path: p(),
            rows: d.len(),
            got_s: d.duration_s(),
            min_s: rules.min_duration_s,
        });
    }
    Ok(d)
}

/// Reads up to the header line (its number and its text): blank lines are skipped, and
/// `# key = value` comments go into `meta`.
fn read_header<'t>(
    lines: &mut impl Iterator<Item = (usize, &'t str)>,
    meta: &mut BTreeMap<String, String>,
    path: &Path,
) -> Result<(usize, &'t str), DataError> {
    loop {
        let Some((n, l)) = lines.next() else {
            return Err(DataError::NoHeader {
                path: path.to_owned(),
                expected: REQUIRED_COLUMNS.join(","),
            });
        };
        let l = l.trim();
        if l.is_empty() {
            continue;
        }
        if let Some(c) = l.strip_prefix('#') {
            if let Some((k, v)) = c.split_once('=') {
                meta.insert(k.trim().to_owned(), v.trim().to_owned());
            }
            continue;
        }
        return Ok((n, l));
    }
}

/// Where each column of a [`Sample`] is in a row: the required ones and the optional load
/// and force.
struct Columns {
    required: [usize; 8],
    load: Option<usize>,
    force: Option<usize>,
}

impl Columns {
    /// The columns in the header `cols` (on line `header_line`); every required one must be
    /// there.
    fn find(cols: &[&str], header_line: usize, path: &Path) -> Result<Self, DataError> {
        let find = |name: &str| cols.iter().position(|c| *c == name);
        let mut required = [0usize; 8];
        for (slot, name) in required.iter_mut().zip(REQUIRED_COLUMNS) {
            *slot = find(name).ok_or_else(|| DataError::MissingColumn {
                path: path.to_owned(),
                line: header_line,
                column: name.to_owned(),
                expected: REQUIRED_COLUMNS.join(","),
            })?;
        }
        Ok(Self {
            required,
            load: find("load_kg"),
            force: find("force_n"),
        })
    }

    /// The sample of row `fields` (line `n`): every value a finite number.
    fn sample(
        &self,
        fields: &[&str],
        cols: &[&str],
        n: usize,
        path: &Path,
    ) -> Result<Sample, DataError> {
        let num = |ix: usize| -> Result<f64, DataError> {
            let raw = fields[ix];
            let bad = |reason: String| DataError::BadValue {
                path: path.to_owned(),
                line: n,
                column: cols[ix].to_owned(),
                reason,
            };
            let v: f64 = raw
                .parse()
                .map_err(|_| bad(format!("`{raw}` is not a number")))?;
            if v.is_finite() {
                Ok(v)
            } else {
                Err(bad(format!("`{raw}` is not a finite number")))
            }
        };
        let idx = &self.required;
        Ok(Sample {
            t_s: num(idx[0])?,
            u_v: num(idx[1])?,
            ps_pa: num(idx[2])?,
            pt_pa: num(idx[3])?,
            x_m: num(idx[4])?,
            p1_pa: num(idx[5])?,
            p2_pa: num(idx[6])?,
            us_v: num(idx[7])?,
            load_kg: self.load.map(num).transpose()?.unwrap_or(0.0),
            force_n: self.force.map(num).transpose()?.unwrap_or(0.0),
        })
    }
}

/// Checks the step from time `prev_s` to `t_s` (line `n`): increasing, and the sampling
/// period within its tolerance.
fn check_step(
    prev_s: f64,
    t_s: f64,
    rules: &DataRules,
    n: usize,
    path: &Path,
) -> Result<(), DataError> {
    let step = t_s - prev_s;
    if step <= 0.0 {
        return Err(DataError::Time {
            path: path.to_owned(),
            line: n,
            reason: format!("time does not increase ({prev_s} then {t_s})"),
        });
    }
    if (step - rules.dt_s).abs() > rules.dt_tolerance * rules.dt_s {
        return Err(DataError::Time {
            path: path.to_owned(),
            line: n,
            reason: format!(
                "step of {step:.6} s; the sampling period must be {} s (give the data's \
                 period with --dt-ms, or resample)",
                rules.dt_s
            ),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(rows: usize, f: impl Fn(usize) -> String) -> String {
        let mut s = String::from("# experiment = t\nt_s,u_v,ps_pa,pt_pa,x_m,p1_pa,p2_pa,us_v\n");
        for i in 0..rows {
            s.push_str(&f(i));
            s.push('\n');
        }
        s
    }

    fn row(i: usize) -> String {
        format!("{},0.5,1.4e7,3e5,0.5,5e6,7e6,0.1", i as f64 * 1e-3)
    }

    fn err(text: &str) -> String {
        parse_csv(text, Path::new("d.csv"), &DataRules::default())
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn round_trip_is_exact() {
        let mut d = ExperimentData {
            name: "x".into(),
            dt_s: 1e-3,
            ..Default::default()
        };
        d.meta.insert("experiment".into(), "x".into());
        d.meta.insert("true.valve.gain".into(), "0.9907".into());
        for i in 0..1500 {
            let t = i as f64 * 1e-3;
            d.push(Sample {
                t_s: t,
                u_v: (t * 7.0).sin() / 3.0,
                ps_pa: 1.4e7 + t,
                pt_pa: 3e5,
                load_kg: 100.0,
                x_m: 0.5 + 1e-7 * i as f64,
                p1_pa: 5.1e6 / 3.0,
                p2_pa: 7e6,
                us_v: 0.1,
                force_n: 0.0,
            });
        }
        let back = parse_csv(&d.to_csv(), Path::new("x.csv"), &DataRules::default()).unwrap();
        assert_eq!(back.u_v, d.u_v);
        assert_eq!(back.x_m, d.x_m);
        assert_eq!(back.p1_pa, d.p1_pa);
        assert_eq!(back.load_kg, d.load_kg);
        assert_eq!(back.name, "x");
        assert_eq!(back.truth().get("valve.gain"), Some(&0.9907));
    }

    #[test]
    fn bad_data_is_refused_with_file_line_and_column() {
        assert!(err("# only comments\n").contains("no header"));
        let e = err("t_s,u_v,ps_pa,pt_pa,x_m,p1_pa,p2_pa\n0,0,0,0,0,0,0\n");
        assert!(
            e.contains("d.csv") && e.contains("`us_v` is missing"),
            "{e}"
        );
        let e = err(&file(2000, |i| {
            if i == 7 {
                "0.007,0.5,1.4e7,3e5,NaN,5e6,7e6,0.1".into()
            } else {
                row(i)
            }
        }));
        assert!(
            e.contains("line 10, column `x_m`") && e.contains("finite"),
            "{e}"
        );
        let e = err(&file(2000, |i| {
            if i == 3 {
                "0.003,0.5,1.4e7,3e5,abc,5e6,7e6,0.1".into()
            } else {
                row(i)
            }
        }));
        assert!(e.contains("line 6, column `x_m`: `abc`"), "{e}");
        let e = err(&file(2000, |i| if i == 5 { row(3) } else { row(i) }));
        assert!(
            e.contains("line 8, column `t_s`: time does not increase"),
            "{e}"
        );
        let e = err(&file(2000, |i| {
            format!("{},0.5,1.4e7,3e5,0.5,5e6,7e6,0.1", i as f64 * 2e-3)
        }));
        assert!(e.contains("sampling period must be 0.001 s"), "{e}");
        let e = err(&file(500, row));
        assert!(e.contains("0.500 s of data (500 rows)"), "{e}");
        let e = err(&file(
            2000,
            |i| if i == 9 { "0.009,1".into() } else { row(i) },
        ));
        assert!(e.contains("line 12: 2 fields"), "{e}");
    }

    #[test]
    fn extra_columns_are_ignored_and_optional_ones_default() {
        let mut s = String::from("t_s,x_m,junk,u_v,ps_pa,pt_pa,p1_pa,p2_pa,us_v\n");
        for i in 0..1200 {
            s.push_str(&format!(
                "{},0.5,z,0.1,1.4e7,3e5,5e6,7e6,0.1\n",
                i as f64 * 1e-3
            ));
        }
        let d = parse_csv(&s, Path::new("rec.csv"), &DataRules::default()).unwrap();
        assert_eq!(d.len(), 1200);
        assert!(d.load_kg.iter().all(|&m| m == 0.0));
        assert_eq!(d.name, "rec");
    }
}
