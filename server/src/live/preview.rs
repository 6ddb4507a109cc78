//! The dashboard's live EEG traces: every 50 ms, the samples that arrived since the last send,
//! of a few channels (the SSVEP and motor sites), halved in rate by averaging pairs, in µV.
//! Nothing is read or sent while no experimenter is connected.

use std::sync::Arc;
use std::time::Duration;

use noir_decode::channels;
use noir_protocol::ServerMessage;
use noir_protocol::session::EegPreview;

use super::eeg::EegStream;
use crate::config::EegConfig;
use crate::hub::Hub;
use crate::recording::units::VoltageUnit;

/// How often new samples go out (20 messages a second; the page draws every frame).
pub const PREVIEW_EVERY: Duration = Duration::from_millis(50);
/// Most channels shown.
pub const MAX_CHANNELS: usize = 6;

/// The channels shown: the first two SSVEP sites and the first motor sites, in that order.
pub fn preview_channels(ch_names: &[String], eeg: &EegConfig) -> Vec<usize> {
    let mut picked: Vec<usize> = Vec::new();
    let sets = [&eeg.ssvep_channels[..], &eeg.mi_channels[..]];
    for (set, n) in sets.into_iter().zip([2, MAX_CHANNELS]) {
        let wanted: Vec<&str> = set.iter().map(String::as_str).collect();
        let Ok(found) = channels::pick_any(ch_names, &wanted) else {
            continue;
        };
        for c in found.into_iter().take(n) {
            if !picked.contains(&c) && picked.len() < MAX_CHANNELS {
                picked.push(c);
            }
        }
    }
    if picked.is_empty() {
        picked = (0..ch_names.len().min(MAX_CHANNELS)).collect();
    }
    picked
}

/// Channel-major rows of `picked`, pairs averaged, channel `c` scaled by `scale(c)`.
pub fn decimate(
    data: &[f64],
    n_channels: usize,
    picked: &[usize],
    scale: impl Fn(usize) -> f64,
) -> Vec<Vec<f32>> {
    let n = data.len() / n_channels.max(1);
    picked
        .iter()
        .map(|&c| {
            let scale = scale(c);
            data[c * n..(c + 1) * n]
                .chunks_exact(2)
                .map(|p| ((p[0] + p[1]) * 0.5 * scale) as f32)
                .collect()
        })
        .collect()
}

/// µV per sample unit of `unit`; a unit that is not a voltage (or none) is drawn as it is:
/// the preview only draws, and the source's missing unit was logged when it opened.
fn microvolts_per_unit(unit: Option<&String>) -> f64 {
    unit.and_then(|u| VoltageUnit::parse(u))
        .map_or(1.0, VoltageUnit::microvolts_per_unit)
}

/// Send the traces until the server shuts down.
pub async fn run(hub: Arc<Hub>, eeg: Arc<EegStream>, config: EegConfig) {
    let mut shutdown = hub.subscribe_shutdown();
    let mut sent_to_us: Option<i64> = None;
    loop {
        tokio::select! {
            _ = shutdown.wait_for(|s| *s) => return,
            () = tokio::time::sleep(PREVIEW_EVERY) => {}
        }
        if !hub.has_experimenter() {
            sent_to_us = None;
            continue;
        }
        let (Some(info), Some((oldest_us, newest_us))) = (eeg.info(), eeg.span_us()) else {
            continue;
        };
        let period_us = 1e6 / info.sfreq_hz;
        // Start where the last message ended, or with the last second on a first send.
        let start_us = sent_to_us.unwrap_or(newest_us - 1_000_000).max(oldest_us);
        // Whole pairs of samples, so the halved rate stays on one grid.
        let n_samples = (((newest_us - start_us) as f64 / period_us).floor() as usize) / 2 * 2;
        if n_samples < 2 {
            continue;
        }
        let window_s = n_samples as f64 / info.sfreq_hz;
        let Ok(window) = eeg.window(start_us, window_s) else {
            sent_to_us = None;
            continue;
        };
        let picked = preview_channels(&window.ch_names, &config);
        let samples_uv = decimate(&window.data, window.n_channels(), &picked, |c| {
            microvolts_per_unit(info.ch_units.get(c))
        });
        sent_to_us = Some(window.start_us + (window_s * 1e6).round() as i64);
        hub.send_to_experimenters(&ServerMessage::EegPreview {
            preview: EegPreview {
                t_first_server_us: window.start_us,
                sfreq_hz: info.sfreq_hz / 2.0,
                ch_names: picked.iter().map(|&c| window.ch_names[c].clone()).collect(),
                samples_uv,
            },
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pairs_are_averaged_per_channel() {
        // 2 channels x 4 samples, channel-major.
        let data = [1.0, 3.0, 5.0, 7.0, 10.0, 20.0, 30.0, 40.0];
        let rows = decimate(&data, 2, &[1, 0], |_| 2.0);
        assert_eq!(rows, vec![vec![30.0, 70.0], vec![4.0, 12.0]]);
    }
}
