//! `teleop-robot paper` end to end: one run writes `paper.md` with every section of the
//! paper it reproduces, a PNG for each figure it links, and the side-by-side table with the
//! paper's value beside ours for every result.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;
use std::time::Duration;

use teleop_tests::harness::{Station, bins, scratch_file};

/// A release build runs everything in about a minute on 2 cores; a slow, shared machine gets
/// ten times that.
const RUN_TIMEOUT: Duration = Duration::from_secs(900);

#[test]
fn the_paper_command_writes_every_figure_and_the_side_by_side_table() {
    let bins = bins().unwrap();
    let dir = scratch_file("paper-out").unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    let args: Vec<String> = [
        "paper",
        "--out",
        &dir.display().to_string(),
        "--search-budget",
        "300",
    ]
    .iter()
    .map(|s| (*s).to_owned())
    .collect();
    let mut p = Station::spawn("paper", &bins.robot, &bins.root, &args).unwrap();
    let status = p.wait_exit(RUN_TIMEOUT).unwrap();
    assert!(status.success(), "{}", p.context());

    let md = std::fs::read_to_string(dir.join("paper.md")).unwrap();
    check_sections(&md);
    check_figures(&md, &dir);
    let table = side_by_side_table(&md);
    check_table_sentences(&md, &table);
    check_table3(&md);

    // stdout names the files written, every one of them present.
    let files: Vec<String> = p
        .all_lines()
        .iter()
        .filter_map(|v| v.get("raw").and_then(|r| r.as_str()).map(str::to_owned))
        .collect();
    assert_eq!(files.len(), 11, "{files:?}");
    assert!(files.iter().all(|f| Path::new(f).is_file()));
}

/// Every section of the paper the run reproduces.
fn check_sections(md: &str) {
    for section in [
        "## Side by side",
        "## Simulator validity (paper Fig. 9)",
        "## Search behaviour (paper Figs. 10–12)",
        "## Table 3",
        "### The paper's rows on our rig",
        "## Pressure drop (paper 5.2, Figs. 13–14)",
        "## Mass disturbance (paper 5.3, Fig. 15)",
        "## Contact with the tuner on (paper 5.4, 5.4.1, Figs. 21–22)",
    ] {
        assert!(md.contains(section), "no `{section}` in:\n{md}");
    }
}

/// Every figure linked exists and is a PNG of real content.
fn check_figures(md: &str, dir: &Path) {
    let images: Vec<&str> = md
        .split("](")
        .skip(1)
        .filter_map(|s| s.split(')').next())
        .filter(|s| s.ends_with(".png"))
        .collect();
    assert_eq!(images.len(), 10, "{images:?}");
    for name in &images {
        let bytes = std::fs::read(dir.join(name)).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{name}");
        assert!(bytes.len() > 10_000, "{name}: {} bytes", bytes.len());
    }
}

/// The side-by-side table's rows: every result, the paper's value and ours, and a reason.
fn side_by_side_table(md: &str) -> Vec<&str> {
    let table: Vec<&str> = md
        .split("## Side by side")
        .nth(1)
        .unwrap()
        .lines()
        .skip_while(|l| !l.starts_with("| Result"))
        .skip(2)
        .take_while(|l| l.starts_with('|'))
        .collect();
    assert_eq!(table.len(), 8, "{table:#?}");
    for row in &table {
        let cells: Vec<&str> = row.trim_matches('|').split(" | ").collect();
        assert_eq!(cells.len(), 4, "{row}");
        assert!(cells.iter().all(|c| !c.trim().is_empty()), "{row}");
    }
    table
}

/// The sentences that assemble figures say what the figures say.
fn check_table_sentences(md: &str, table: &[&str]) {
    let row_of = |result: &str| {
        table
            .iter()
            .find(|r| r.starts_with(&format!("| {result} |")))
            .map(|r| r.trim_matches('|').split(" | ").collect::<Vec<_>>())
            .unwrap_or_else(|| panic!("no `{result}` row"))
    };
    let rows = row_of("Table 3, rows A–G on our rig");
    assert!(
        rows[2].contains("; falls at every row") || rows[2].contains("; rises at "),
        "{rows:?}"
    );
    let unstable = rows[3]
        .split("On our model ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .and_then(|n| n.parse::<usize>().ok());
    assert!(unstable.is_some_and(|n| n <= 7), "{rows:?}");
    let search = row_of("Search behaviour (Figs. 10–12)");
    if md.contains("| none passed |") {
        assert!(search[3].starts_with("not comparable"), "{search:?}");
    } else {
        assert!(search[3].contains(" on speed ("), "{search:?}");
    }
}

/// Table 3 as applied, and its rows A–G on our rig.
fn check_table3(md: &str) {
    // Gains A's first window is the same in the tuned run and in the run with gains A
    // throughout (they differ only from the first switch on).
    let first = md
        .lines()
        .find(|l| l.starts_with("| 0 (gains A) | "))
        .expect("gains A's row of Table 3 as applied");
    let cells: Vec<&str> = first.trim_matches('|').split(" | ").collect();
    assert_eq!(cells[4].trim(), cells[5].trim(), "{first}");
    assert_eq!(cells[6].trim(), "1.00", "{first}");

    // Each row A–G with a finite ISE.
    for label in ["A", "B", "C", "D", "E", "F", "G"] {
        let row = md
            .lines()
            .find(|l| l.starts_with(&format!("| {label} | ")))
            .unwrap_or_else(|| panic!("no row {label}"));
        let ours: f64 = row.split(" | ").nth(6).unwrap().trim().parse().unwrap();
        assert!(ours.is_finite() && ours > 0.0, "{row}");
    }
}
