//! Does a stream fit the configuration? Its channels must hold the configured SSVEP and MI sets
//! (by site name), and its rate must be the configured one when one is given. Checked when a
//! source opens, so a wrong cap or amplifier setting is an error at the start, not a silently
//! wrong decoder later.

use thiserror::Error;

use super::montage::{self, MontageError};
use super::replay::StreamInfo;
use crate::config::EegConfig;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum MismatchError {
    #[error("stream {stream}: eeg.ssvep_channels: {0}", stream = .1)]
    Ssvep(MontageError, String),
    #[error("stream {stream}: eeg.mi_channels: {0}", stream = .1)]
    Mi(MontageError, String),
    #[error("stream {stream} runs at {got_hz} Hz but eeg.sfreq_hz is {want_hz} Hz")]
    Rate {
        stream: String,
        got_hz: f64,
        want_hz: f64,
    },
}

/// Channel indices of the SSVEP and MI sets in the stream.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Picks {
    pub ssvep: Vec<usize>,
    pub mi: Vec<usize>,
}

pub fn stream_matches(info: &StreamInfo, config: &EegConfig) -> Result<Picks, MismatchError> {
    if config.sfreq_hz > 0.0 && (info.sfreq_hz - config.sfreq_hz).abs() > 1e-9 {
        return Err(MismatchError::Rate {
            stream: info.name.clone(),
            got_hz: info.sfreq_hz,
            want_hz: config.sfreq_hz,
        });
    }
    let ssvep = montage::resolve("ssvep", &info.ch_names, &config.ssvep_channels)
        .map_err(|e| MismatchError::Ssvep(e, info.name.clone()))?;
    let mi = montage::resolve("mi", &info.ch_names, &config.mi_channels)
        .map_err(|e| MismatchError::Mi(e, info.name.clone()))?;
    Ok(Picks { ssvep, mi })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::acquisition::sim::SimConfig;
    use crate::config::Config;

    fn sim_info() -> StreamInfo {
        let c = SimConfig::default();
        StreamInfo {
            name: "sim".into(),
            n_channels: c.ch_names.len(),
            sfreq_hz: c.sfreq_hz,
            ch_units: vec!["volts".into(); c.ch_names.len()],
            ch_names: c.ch_names,
        }
    }

    #[test]
    fn the_simulator_fits_the_embedded_config() {
        let config = Config::embedded().unwrap();
        let picks = stream_matches(&sim_info(), &config.eeg).unwrap();
        assert_eq!((picks.ssvep.len(), picks.mi.len()), (8, 11));
    }

    #[test]
    fn a_wrong_cap_or_rate_is_named() {
        let mut config = Config::embedded().unwrap().eeg;
        let mut info = sim_info();
        info.ch_names.retain(|n| n != "Oz");
        let err = stream_matches(&info, &config).unwrap_err().to_string();
        assert!(
            err.starts_with(
                "stream sim: eeg.ssvep_channels: ssvep: no channel of the stream is \"Oz\""
            ),
            "{err}"
        );
        config.sfreq_hz = 500.0;
        assert_eq!(
            stream_matches(&sim_info(), &config)
                .unwrap_err()
                .to_string(),
            "stream sim runs at 250 Hz but eeg.sfreq_hz is 500 Hz"
        );
    }
}
