//! `metrics.csv`: one row per `train.log_every_updates` updates, its columns the fields of
//! [`MetricsRow`] (written by serde, read back by name), and the running sums a row is made of.

use super::evaluate::EvalResult;
use super::select::SelectScore;
use crate::env::{flags, StepInfo};
use crate::sac::UpdateStats;
use crate::store::atomic_write;
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One row of `metrics.csv`. Means over the updates, environment steps or finished episodes
/// since the previous row (NaN where there were none); `eval_*` are NaN on rows without an
/// evaluation.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MetricsRow {
    /// Environment steps so far (transitions collected).
    pub env_steps: u64,
    /// Gradient updates so far.
    pub updates: u64,
    /// Episodes finished so far.
    pub episodes: u64,
    /// Training wall-clock so far, summed over sessions, s.
    pub wall_s: f64,
    /// Environment steps per second since the previous row.
    pub env_steps_per_s: f64,
    /// Updates per second since the previous row.
    pub updates_per_s: f64,
    /// Mean return of the training episodes that ended.
    pub ep_return: f64,
    /// Mean over those episodes of their mean |e|, m.
    pub ep_mean_err: f64,
    /// Mean length of those episodes, steps.
    pub ep_len: f64,
    /// Training episodes ended by a collision.
    pub collisions: u64,
    /// Training episodes ended by losing the target.
    pub lost: u64,
    /// Mean tracking term r_e per environment step (eq. 7).
    pub r_e: f64,
    /// Mean velocity penalty r_v per step, before its weight k_v (eq. 9).
    pub r_v: f64,
    /// Mean effort penalty r_u per step, before its weight k_u (eq. 10).
    pub r_u: f64,
    /// Mean critic loss (of the two critics).
    pub q_loss: f64,
    /// Mean actor loss.
    pub actor_loss: f64,
    /// Mean CAPS smoothness loss (0 without the terms).
    pub smooth_loss: f64,
    /// Mean temperature alpha.
    pub alpha: f64,
    /// Mean log pi of the sampled actions.
    pub log_pi: f64,
    /// Mean Q of the sampled actions.
    pub q_mean: f64,
    /// Mean return of the deterministic evaluation.
    pub eval_return: f64,
    /// Mean |e| of the evaluation, m.
    pub eval_err: f64,
    /// Evaluation episodes ended by a collision.
    pub eval_collisions: f64,
    /// Evaluation episodes ended by losing the target.
    pub eval_lost: f64,
    /// Geometric mean over the selection cells of the cell's median-run |e|, cm: the score of
    /// [`super::select`].
    pub select_cm: f64,
    /// Geometric mean over the selection cells of the cell's mean |e|, cm.
    pub select_mean_cm: f64,
    /// Diverging runs in the selection cells.
    pub select_diverged: f64,
    /// Runs with a collision in the selection cells.
    pub select_collisions: f64,
    /// Peak resident memory of the process, MiB.
    pub peak_rss_mb: f64,
}

/// Running sums between two metrics rows (saved in every checkpoint, so a resumed run writes
/// the rows an uninterrupted one would).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Window {
    episodes: u64,
    ep_return: f64,
    ep_err: f64,
    ep_len: f64,
    collisions: u64,
    lost: u64,
    env_steps: u64,
    r_e: f64,
    r_v: f64,
    r_u: f64,
    updates: u64,
    q_loss: f64,
    actor_loss: f64,
    smooth_loss: f64,
    alpha: f64,
    log_pi: f64,
    q_mean: f64,
    /// Wall-clock seconds of the window in earlier sessions.
    pub secs: f64,
}

impl Window {
    /// One environment step's outcome (and its episode's, when it ended).
    pub fn record_step(&mut self, inf: &StepInfo) {
        self.env_steps += 1;
        self.r_e += f64::from(inf.r_e);
        self.r_v += f64::from(inf.r_v);
        self.r_u += f64::from(inf.r_u);
        if inf.done() {
            self.episodes += 1;
            self.ep_return += f64::from(inf.ep_return);
            self.ep_err += f64::from(inf.ep_mean_err);
            self.ep_len += f64::from(inf.ep_len);
            self.collisions += u64::from(inf.flags & flags::COLLISION != 0);
            self.lost += u64::from(inf.flags & flags::LOST != 0);
        }
    }

    /// One update's statistics.
    pub fn record_update(&mut self, s: &UpdateStats) {
        self.updates += 1;
        self.q_loss += 0.5 * f64::from(s.q1_loss + s.q2_loss);
        self.actor_loss += f64::from(s.actor_loss);
        self.smooth_loss += f64::from(s.smooth_loss);
        self.alpha += f64::from(s.alpha);
        self.log_pi += f64::from(s.log_pi);
        self.q_mean += f64::from(s.q_mean);
    }

    /// The row of this window, `secs` long in all, at the run's counters.
    pub fn row(
        &self,
        env_steps: u64,
        updates: u64,
        episodes: u64,
        wall_s: f64,
        secs: f64,
        eval: Option<EvalResult>,
    ) -> MetricsRow {
        let per = |x: f64, k: u64| if k > 0 { x / k as f64 } else { f64::NAN };
        let nan = f64::NAN;
        MetricsRow {
            env_steps,
            updates,
            episodes,
            wall_s,
            env_steps_per_s: self.env_steps as f64 / secs,
            updates_per_s: self.updates as f64 / secs,
            ep_return: per(self.ep_return, self.episodes),
            ep_mean_err: per(self.ep_err, self.episodes),
            ep_len: per(self.ep_len, self.episodes),
            collisions: self.collisions,
            lost: self.lost,
            r_e: per(self.r_e, self.env_steps),
            r_v: per(self.r_v, self.env_steps),
            r_u: per(self.r_u, self.env_steps),
            q_loss: per(self.q_loss, self.updates),
            actor_loss: per(self.actor_loss, self.updates),
            smooth_loss: per(self.smooth_loss, self.updates),
            alpha: per(self.alpha, self.updates),
            log_pi: per(self.log_pi, self.updates),
            q_mean: per(self.q_mean, self.updates),
            eval_return: eval.map_or(nan, |e| e.mean_return),
            eval_err: eval.map_or(nan, |e| e.mean_err),
            eval_collisions: eval.map_or(nan, |e| e.collisions as f64),
            eval_lost: eval.map_or(nan, |e| e.lost as f64),
            select_cm: nan,
            select_mean_cm: nan,
            select_diverged: nan,
            select_collisions: nan,
            peak_rss_mb: peak_rss_mb(),
        }
    }
}

impl MetricsRow {
    /// The row with the selection cells' measure, when one was taken.
    pub fn with_select(mut self, select: Option<SelectScore>) -> Self {
        if let Some(s) = select {
            self.select_cm = s.geo_median_cm;
            self.select_mean_cm = s.geo_mean_cm;
            self.select_diverged = s.diverged as f64;
            self.select_collisions = s.collisions as f64;
        }
        self
    }
}

/// The header line of `metrics.csv`: the field names of [`MetricsRow`], in order.
pub fn header() -> String {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.serialize(MetricsRow::default())
        .expect("a row serialises");
    let bytes = w.into_inner().expect("an in-memory writer");
    String::from_utf8_lossy(&bytes)
        .lines()
        .next()
        .unwrap_or_default()
        .to_string()
}

/// `row` as one CSV line, newline included (written with one `write` call, so a kill leaves
/// whole rows and at most one cut-off last line).
pub fn line(row: &MetricsRow) -> Result<Vec<u8>> {
    let mut w = csv::WriterBuilder::new()
        .has_headers(false)
        .from_writer(Vec::new());
    w.serialize(row)?;
    w.into_inner().map_err(|e| anyhow::anyhow!("{e}"))
}

/// Start a fresh `metrics.csv` holding the header only.
pub fn create(path: &Path) -> Result<()> {
    atomic_write(path, format!("{}\n", header()).as_bytes())
}

/// Keep only the metrics rows of updates <= `updates` (drops rows a killed session wrote after
/// its last checkpoint, so a resumed log has no duplicates), and only whole rows: a line cut
/// short by a kill (no newline, or too few columns) is dropped. A file with another header is
/// refused.
pub fn truncate(path: &Path, updates: u64) -> Result<()> {
    if !path.exists() {
        return create(path);
    }
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let want = header();
    let found = text.lines().next().unwrap_or("");
    anyhow::ensure!(
        found == want,
        "{}: its header is not this version's metrics header {want:?}",
        path.display()
    );
    let cols = want.split(',').count();
    let whole = text.rfind('\n').map_or("", |end| &text[..end]);
    let mut kept = format!("{want}\n");
    for line in whole.lines().skip(1) {
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() == cols && fields[1].parse::<u64>().is_ok_and(|u| u <= updates) {
            kept.push_str(line);
            kept.push('\n');
        }
    }
    atomic_write(path, kept.as_bytes())
}

/// Peak resident set size of this process, MiB (Linux; 0 elsewhere).
pub fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map(|kb| kb / 1024.0)
        .unwrap_or(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_row_round_trips_by_name_and_the_header_names_every_field() {
        let h = header();
        assert!(
            h.starts_with("env_steps,updates,episodes,wall_s,")
                && h.contains(",r_e,r_v,r_u,")
                && h.ends_with(",peak_rss_mb"),
            "{h}"
        );
        let mut w = Window::default();
        let inf = StepInfo {
            r_e: 0.5,
            r_v: 0.25,
            r_u: 0.125,
            flags: flags::TRUNCATED,
            ep_len: 400,
            ep_return: 12.0,
            ..StepInfo::default()
        };
        w.record_step(&inf);
        w.record_step(&StepInfo {
            r_e: 0.25,
            ..StepInfo::default()
        });
        let row = w.row(32, 10, 1, 1.5, 0.5, None);
        assert_eq!(
            (
                row.r_e,
                row.r_v,
                row.episodes,
                row.ep_return,
                row.env_steps_per_s
            ),
            (0.375, 0.125, 1, 12.0, 4.0)
        );
        assert!(
            row.q_loss.is_nan() && row.eval_err.is_nan() && row.select_cm.is_nan(),
            "no update, no evaluation: NaN"
        );
        let dir = std::env::temp_dir().join(format!("mavtrack-metrics-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("metrics.csv");
        create(&path).unwrap();
        let mut text = std::fs::read_to_string(&path).unwrap();
        text.push_str(&String::from_utf8(line(&row).unwrap()).unwrap());
        text.push_str("999,20,0,1"); // a row cut short by a kill
        std::fs::write(&path, text).unwrap();
        truncate(&path, 10).unwrap();
        let back: Vec<MetricsRow> = csv::Reader::from_path(&path)
            .unwrap()
            .deserialize()
            .map(|r| r.unwrap())
            .collect();
        assert_eq!(back.len(), 1);
        assert_eq!((back[0].r_e, back[0].updates), (row.r_e, 10));
        assert!(back[0].q_loss.is_nan());
    }
}
