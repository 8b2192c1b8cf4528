//! The operator loop's per-tick trace: one CSV row per tick (`--trace-csv`) and the same
//! fields as JSON for the recording's `/operator/trace` topic.

use std::io::Write;
use std::path::PathBuf;

use teleop_common::schema::TraceRow;

use super::OperatorError;
use crate::tick::OpSample;

/// The header of the per-tick trace (`--trace-csv`).
pub const TRACE_HEADER: &str = TraceRow::CSV_HEADER;

/// `Some(v)` if finite (JSON has no NaN or ∞).
pub(super) fn opt(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// Writes the per-tick trace; a write error is reported once and ends the trace, never the run.
#[derive(Debug)]
pub(super) struct Trace {
    out: Option<std::io::BufWriter<std::fs::File>>,
    path: PathBuf,
    rows: u64,
}

impl Trace {
    /// A trace into `path` (None: no trace).
    pub(super) fn create(path: Option<PathBuf>) -> Result<Option<Trace>, OperatorError> {
        let Some(path) = path else { return Ok(None) };
        let f = std::fs::File::create(&path)
            .map_err(|e| OperatorError::Trace(path.display().to_string(), e.to_string()))?;
        let mut out = std::io::BufWriter::new(f);
        writeln!(out, "{TRACE_HEADER}")
            .map_err(|e| OperatorError::Trace(path.display().to_string(), e.to_string()))?;
        Ok(Some(Trace {
            out: Some(out),
            path,
            rows: 0,
        }))
    }

    /// One row.
    pub(super) fn row(&mut self, s: &OpSample) {
        let Some(out) = self.out.as_mut() else { return };
        let r = trace_row(s).write_csv(out);
        self.rows += 1;
        let r = r.and_then(|()| {
            if self.rows.is_multiple_of(1000) {
                out.flush()
            } else {
                Ok(())
            }
        });
        if let Err(e) = r {
            tracing::error!(path = %self.path.display(), "trace CSV write failed, trace stopped: {e}");
            self.out = None;
        }
    }

    /// Flushes what is left.
    pub(super) fn finish(&mut self) {
        if let Some(mut out) = self.out.take()
            && let Err(e) = out.flush()
        {
            tracing::error!(path = %self.path.display(), "trace CSV flush failed: {e}");
        }
    }
}

/// The trace row of a tick (recorded as JSON, written as CSV).
pub(super) fn trace_row(s: &OpSample) -> TraceRow {
    let st = s.state.map(|(st, _)| st);
    TraceRow {
        t_s: s.t_s,
        device_m: s.sp.device_m,
        setpoint_m: s.cmd.setpoint_pos_m,
        deadman: s.cmd.deadman,
        clutch: s.sp.clutch,
        enabled: s.enabled,
        robot_pos_m: st.map_or(f64::NAN, |x| x.pos_m),
        robot_force_n: st.map_or(f64::NAN, |x| x.force_n),
        robot_safety: st.map(|x| x.safety),
        state_age_ms: s.state_age_s * 1e3,
        force_target_n: s.force_target_n,
        force_hand_n: s.force_hand_n,
        force_status: format!("{:?}", s.force.status),
        pc_damping_n_s_per_m: s.pc.damping_n_s_per_m,
        pc_energy_j: s.pc.energy_j,
        link_ok: s.link_ok,
    }
}
