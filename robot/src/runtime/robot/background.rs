//! The station's background threads (tuner, re-identification) and the fan-out that feeds
//! them the loop's samples through the one state observer.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;

use teleop_common::msg::{ModelOutcome, ModelParam, ModelReport};

use super::parts::{RobotRun, StationError};
use crate::hydraulics::HydraulicModel;
use crate::identify::online::{OnlineConfig, OnlineIdentifier};
use crate::identify::window::MeasurementWindow;
use crate::plant::observer::StateObserver;
use crate::runtime::fanout::Fanout;
use crate::runtime::msg::LoopCounters;
use crate::runtime::reident::{self, ReidentParts, ReidentStatus};
use crate::runtime::status::TunerStatus;
use crate::runtime::tuner::{self, LiveSettings, TunerParts};
use crate::tuning::core::{CoreSettings, ModelSwap, TunerCore, TunerRecord};
use crate::tuning::sample::LoopSample;
use crate::tuning::search::SearchSettings;
use crate::tuning::shadow::Shadow;
use crate::tuning::switch::IntelligentSwitch;

/// The background side of the station: the tuner and re-identification threads, the one
/// state observer that feeds them, and the channels to the publisher and the loop.
pub(super) struct Background {
    pub(super) tuner: Option<JoinHandle<u64>>,
    pub(super) reident: Option<JoinHandle<()>>,
    pub(super) online: Option<OnlineConfig>,
    pub(super) tuner_status: Arc<TunerStatus>,
    pub(super) reident_status: Arc<ReidentStatus>,
    pub(super) fanout: Option<Fanout>,
    pub(super) tuning_rx: Option<mpsc::Receiver<TunerRecord>>,
    pub(super) model_rx: Option<mpsc::Receiver<ModelReport>>,
    pub(super) model_start: Option<ModelReport>,
    pub(super) switch_rx: Option<rtrb::Consumer<IntelligentSwitch>>,
    /// Whatever ends the station from here on, the background threads are told to stop.
    pub(super) _cancel_on_drop: CancelOnDrop,
}

impl Background {
    pub(super) fn start(
        r: &RobotRun,
        cancel: &Arc<AtomicBool>,
        counters: &Arc<LoopCounters>,
    ) -> Result<Self, StationError> {
        let cfg = &r.config;
        let tuner_on = cfg.tuner.enabled;
        let online = cfg.tuner.online().filter(|_| tuner_on);
        let mut bg = Self {
            tuner: None,
            reident: None,
            online,
            tuner_status: Arc::new(TunerStatus::default()),
            reident_status: Arc::new(ReidentStatus::default()),
            fanout: None,
            tuning_rx: None,
            model_rx: None,
            model_start: tuner_on.then(|| model_start(r, online)),
            switch_rx: None,
            _cancel_on_drop: CancelOnDrop(Arc::clone(cancel)),
        };
        let (tuner_swap_tx, tuner_swap_rx) = mpsc::channel();
        let (fanout_swap_tx, fanout_swap_rx) = mpsc::channel();
        let reident_tx = match online {
            Some(oc) => {
                Some(bg.start_reident(r, oc, cancel, vec![tuner_swap_tx, fanout_swap_tx])?)
            }
            None => None,
        };
        let tuner_tx = if tuner_on {
            Some(bg.start_tuner(r, cancel, tuner_swap_rx)?)
        } else {
            None
        };
        let observer = StateObserver::new(HydraulicModel::new(r.nominal.clone()));
        bg.fanout = Some(Fanout::new(
            observer,
            tuner_tx,
            reident_tx,
            bg.reident.is_some().then_some(fanout_swap_rx),
            Arc::clone(counters),
        ));
        Ok(bg)
    }

    /// The re-identification thread; returns its queue of samples.
    fn start_reident(
        &mut self,
        r: &RobotRun,
        oc: OnlineConfig,
        cancel: &Arc<AtomicBool>,
        swaps: Vec<mpsc::Sender<ModelSwap>>,
    ) -> Result<rtrb::Producer<LoopSample>, StationError> {
        let cfg = &r.config;
        let period_s = cfg.loop_.period_ms * 1e-3;
        let identifier = OnlineIdentifier::new(oc, &r.nominal, None)?;
        let (model_tx, model_rx) = mpsc::channel();
        let (tx, rx) = rtrb::RingBuffer::new(16_384);
        let window_ticks = (oc.window_s / period_s).round() as usize;
        let handle = reident::spawn(ReidentParts {
            identifier,
            rx,
            window: MeasurementWindow::new(window_ticks, period_s),
            window_ticks,
            segment_ticks: (oc.segment_s / period_s).round() as usize,
            pt_pa: r.nominal.supply.pt_pa,
            source: r.shadow_source,
            last_params: self
                .model_start
                .as_ref()
                .map(|m| m.params.clone())
                .unwrap_or_default(),
            swaps,
            reports: model_tx,
            busy_frac: cfg.tuner.busy_frac,
            stop: Arc::clone(cancel),
            status: Arc::clone(&self.reident_status),
            requests: r.requests.clone(),
        })
        .map_err(|e| StationError::Thread("reident", e))?;
        tracing::info!(
            window_s = oc.window_s,
            forgetting = oc.forgetting,
            "online re-identification of the shadow on"
        );
        self.reident = Some(handle);
        self.model_rx = Some(model_rx);
        Ok(tx)
    }

    /// The tuner thread around the core; returns its queue of samples.
    fn start_tuner(
        &mut self,
        r: &RobotRun,
        cancel: &Arc<AtomicBool>,
        swaps: mpsc::Receiver<ModelSwap>,
    ) -> Result<rtrb::Producer<LoopSample>, StationError> {
        let t = &r.config.tuner;
        let period_s = r.config.loop_.period_ms * 1e-3;
        let ticks = |s: f64| (s / period_s).round() as usize;
        let core = TunerCore::new(
            CoreSettings {
                window_ticks: ticks(t.window_s),
                onset_ticks: ticks(t.onset_window_s),
                dt_s: period_s,
                search: SearchSettings {
                    algo: t.algo.search().map(|a| r.search.algo_params(a)),
                    bounds: r.search.bounds,
                    budget_evals: t.budget,
                    seed: t.seed,
                    record_rejections: false,
                    warm_starts: Vec::new(),
                },
            },
            Shadow::new(HydraulicModel::new(r.nominal.clone()), r.search.filtration),
            IntelligentSwitch::new(r.search.switch),
        )?;
        let (tx, rx) = rtrb::RingBuffer::new(16_384);
        let (switch_tx, switch_rx) = rtrb::RingBuffer::new(16);
        let (rep_tx, rep_rx) = mpsc::channel();
        let handle = tuner::spawn(TunerParts {
            core,
            rx,
            switch_tx,
            reports: rep_tx,
            settings: LiveSettings {
                pace: t.pace,
                threads: t.threads,
                busy_frac: t.busy_frac,
            },
            stop: Arc::clone(cancel),
            status: Arc::clone(&self.tuner_status),
            requests: r.requests.clone(),
            swaps: self.reident.is_some().then_some(swaps),
        })
        .map_err(|e| StationError::Thread("tuner", e))?;
        self.tuner = Some(handle);
        self.tuning_rx = Some(rep_rx);
        self.switch_rx = Some(switch_rx);
        Ok(tx)
    }
}

/// What the publisher sends of the shadow's model until the first update (and throughout
/// without one): the starting parameters of the keys re-identification moves.
fn model_start(r: &RobotRun, online: Option<OnlineConfig>) -> ModelReport {
    let mut m = ModelReport {
        t_s: 0.0,
        update: 0,
        version: 0,
        outcome: ModelOutcome::Fixed,
        source: r.shadow_source,
        reidentifying: online.is_some(),
        window_s: online.map_or(0.0, |o| o.window_s),
        busy_ms: 0.0,
        params: Vec::new(),
    };
    if let Some(oc) = online
        && let Ok(id) = OnlineIdentifier::new(oc, &r.nominal, None)
    {
        m.params = id
            .keys()
            .iter()
            .filter_map(|k| {
                let v = r.nominal.get(k)?;
                Some(ModelParam {
                    key: k.clone(),
                    value: v,
                    q025: v,
                    q975: v,
                    shadow: v,
                })
            })
            .collect();
    }
    m
}

/// Sets its flag when dropped.
pub(super) struct CancelOnDrop(Arc<AtomicBool>);

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Release);
    }
}
