//! One CSV file per topic of a recording.

use std::collections::{HashMap, HashSet};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use super::RecordError;
use super::flatten::flatten;
use super::reader::{RecordedMessage, Recording};

// ---- CSV ------------------------------------------------------------------------------------

/// Writes one CSV per topic into `out_dir` (created if missing), returning the files in order
/// of the topics' first messages.
///
/// A file is named after its topic (`/robot/state` → `robot_state.csv`). Its header is `t_s`
/// (log time in seconds, exact decimal) followed by the union of the topic's flattened fields
/// (nested objects joined with `.`, array items as `[i]`: `gains[0]`), in first-seen order
/// ([`Recording::field_order`] when known: the struct's order); a field named `t_s` itself
/// (e.g. [`crate::msg::TuningReport::t_s`]) is headed `msg.t_s`. A message without a field has
/// an empty cell, and so has a `null`. Numbers are written as JSON prints them, strings as
/// text; a cell with `,`, `"`, CR or LF is quoted per RFC 4180. Lines end with LF.
pub fn export_csv(rec: &Recording, out_dir: &Path) -> Result<Vec<PathBuf>, RecordError> {
    std::fs::create_dir_all(out_dir).map_err(|e| RecordError::io(out_dir, e))?;
    // Topics in order of first message, each with its messages.
    let mut order: Vec<&str> = Vec::new();
    let mut by_topic: HashMap<&str, Vec<&RecordedMessage>> = HashMap::new();
    for m in &rec.messages {
        by_topic
            .entry(m.topic.as_str())
            .or_insert_with(|| {
                order.push(m.topic.as_str());
                Vec::new()
            })
            .push(m);
    }
    let mut names = HashSet::new();
    let mut files = Vec::new();
    let mut cells = Vec::new();
    for topic in order {
        let msgs = by_topic.get(topic).map(Vec::as_slice).unwrap_or_default();
        // Columns: the known order first, then any field it lacks, as first seen.
        let mut columns: Vec<String> = rec.field_order.get(topic).cloned().unwrap_or_default();
        let mut index: HashMap<String, usize> = columns
            .iter()
            .enumerate()
            .map(|(i, c)| (c.clone(), i))
            .collect();
        for m in msgs {
            cells.clear();
            flatten(&m.value, "", &mut cells);
            for (k, _) in cells.drain(..) {
                if !index.contains_key(&k) {
                    index.insert(k.clone(), columns.len());
                    columns.push(k);
                }
            }
        }
        let path = out_dir.join(csv_name(topic, &mut names));
        let io_err = |e| RecordError::io(&path, e);
        let mut w = BufWriter::new(File::create(&path).map_err(io_err)?);
        let mut line = String::from(TIME_COLUMN);
        for c in &columns {
            line.push(',');
            // A field of the message named like the time column is headed `msg.t_s`.
            if c == TIME_COLUMN {
                line.push_str("msg.");
            }
            push_cell(&mut line, c);
        }
        line.push('\n');
        w.write_all(line.as_bytes()).map_err(io_err)?;
        let mut row: Vec<Option<String>> = vec![None; columns.len()];
        for m in msgs {
            cells.clear();
            flatten(&m.value, "", &mut cells);
            row.iter_mut().for_each(|c| *c = None);
            for (k, v) in cells.drain(..) {
                if let Some(&i) = index.get(&k) {
                    row[i] = Some(v);
                }
            }
            line.clear();
            line.push_str(&format!(
                "{}.{:09}",
                m.t_ns / 1_000_000_000,
                m.t_ns % 1_000_000_000
            ));
            for c in &row {
                line.push(',');
                if let Some(v) = c {
                    push_cell(&mut line, v);
                }
            }
            line.push('\n');
            w.write_all(line.as_bytes()).map_err(io_err)?;
        }
        w.flush().map_err(io_err)?;
        files.push(path);
    }
    Ok(files)
}

/// Header of the log-time column of every CSV.
const TIME_COLUMN: &str = "t_s";

/// `/robot/state` → `robot_state.csv`, unique within `taken`.
fn csv_name(topic: &str, taken: &mut HashSet<String>) -> String {
    let base: String = topic
        .trim_start_matches('/')
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    let base = if base.is_empty() {
        "topic".to_owned()
    } else {
        base
    };
    let mut name = format!("{base}.csv");
    let mut n = 2;
    while !taken.insert(name.clone()) {
        name = format!("{base}_{n}.csv");
        n += 1;
    }
    name
}

/// Appends `s` as a CSV field, quoted per RFC 4180 when it holds `,`, `"`, CR or LF.
fn push_cell(line: &mut String, s: &str) {
    if s.contains([',', '"', '\r', '\n']) {
        line.push('"');
        line.push_str(&s.replace('"', "\"\""));
        line.push('"');
    } else {
        line.push_str(s);
    }
}
