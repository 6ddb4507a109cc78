//! A Lab Streaming Layer stream as a [`Source`]: resolved by property (`type=EEG`,
//! `name=NetStation`, ...), pulled with liblsl's clock synchronisation and dejittering (so
//! stamps arrive on this machine's LSL clock), then mapped onto the server clock by a
//! [`ClockMap`] that re-measures the LSL-to-server offset every [`CLOCK_EVERY_S`] (tightest
//! bound wins). A stream that disappears is re-resolved and reopened: the chunks say when it was
//! lost and when it is back ([`SourceNote`]), and the ring sees the time it was away as a gap.

use std::sync::Arc;

use super::clock::{Clock, ClockMap};
use super::lsl::{Inlet, Lsl, LslError};
use super::replay::{Chunk, Marker, Source, SourceError, SourceNote, StreamInfo};

/// Seconds of samples liblsl buffers for us while we are not pulling.
const BUFFER_S: f64 = 30.0;
/// How long a pull waits for data.
const PULL_TIMEOUT_S: f64 = 0.05;
/// How often the LSL clock is measured against the server clock (and the inlet's time
/// correction read).
pub const CLOCK_EVERY_S: f64 = 5.0;
/// How long one re-resolve attempt waits while the stream is lost.
const RERESOLVE_ATTEMPT_S: f64 = 0.5;
/// Most channels a stream may advertise: checked before an inlet (and its buffer of
/// [`BUFFER_S`] of samples) is allocated. High-density caps have 256.
pub const MAX_CHANNELS: usize = 1024;
/// Highest nominal rate a stream may advertise, Hz (EEG amplifiers reach 16 kHz).
pub const MAX_SFREQ_HZ: f64 = 50_000.0;

#[derive(Debug)]
pub struct LslSource {
    lsl: Lsl,
    prop: String,
    value: String,
    inlet: Inlet,
    info: StreamInfo,
    clock: ClockMap,
    /// Server time of the last clock measurement.
    clock_at_us: i64,
    /// How long to keep re-resolving a lost stream before giving up (`None`: forever).
    reresolve_s: Option<f64>,
    /// Server time the stream was lost, while it is.
    lost_since_us: Option<i64>,
    /// The chosen stream's `source_id` (empty when its outlet gives none): a re-resolved stream
    /// must be the same source, not another that happens to match the query.
    source_id: String,
    samples: Vec<f32>,
    stamps: Vec<f64>,
}

fn live(stream: &str, e: &LslError) -> SourceError {
    SourceError::Live {
        stream: stream.to_owned(),
        detail: e.to_string(),
    }
}

impl LslSource {
    /// Resolves `query` (`PROP=VALUE`) within `timeout_s` and opens the first stream found;
    /// stamps are µs since this call (a fresh clock: what `noir record` writes). A lost stream
    /// is re-resolved for up to 10 s, then the source fails.
    pub fn open(lsl: Lsl, query: &str, timeout_s: f64) -> Result<Self, SourceError> {
        let mut source = Self::open_on(
            lsl,
            query,
            timeout_s,
            Arc::new(crate::hub::ServerClock::new()),
        )?;
        source.reresolve_s = Some(10.0);
        Ok(source)
    }

    /// [`LslSource::open`] stamping on `clock` (the server's), re-resolving a lost stream for
    /// as long as it takes.
    pub fn open_on(
        lsl: Lsl,
        query: &str,
        timeout_s: f64,
        clock: Arc<dyn Clock>,
    ) -> Result<Self, SourceError> {
        let Some((prop, value)) = query.split_once('=') else {
            return Err(SourceError::Live {
                stream: query.to_owned(),
                detail: "an LSL query is PROP=VALUE, e.g. type=EEG".into(),
            });
        };
        let inlet = Self::connect(&lsl, prop, value, timeout_s, None)?;
        let i = inlet.info();
        let source_id = i.source_id().to_owned();
        let info = StreamInfo {
            name: format!("{} ({} on {})", i.name(), i.stream_type(), i.hostname()),
            n_channels: i.n_channels(),
            sfreq_hz: i.nominal_srate_hz(),
            ch_names: if i.channel_labels().len() == i.n_channels() {
                i.channel_labels().to_vec()
            } else {
                (1..=i.n_channels()).map(|c| format!("ch{c}")).collect()
            },
            // As the outlet declares them; none stated (or not one per channel) stays unstated.
            ch_units: if i.channel_units().len() == i.n_channels() {
                i.channel_units()
                    .iter()
                    .map(|u| crate::recording::units::normalise(u))
                    .collect()
            } else {
                vec![String::new(); i.n_channels()]
            },
        };
        if info.sfreq_hz.is_nan() || info.sfreq_hz <= 0.0 {
            return Err(SourceError::Live {
                stream: info.name,
                detail: "has an irregular rate; EEG needs a nominal sampling rate".into(),
            });
        }
        let lsl_clock = lsl.clone();
        let clock = ClockMap::new(Box::new(move || lsl_clock.local_clock()), clock);
        Ok(Self {
            // Measured just now by ClockMap::new; the first chunk reports it.
            clock_at_us: i64::MIN,
            clock,
            lsl,
            prop: prop.to_owned(),
            value: value.to_owned(),
            inlet,
            info,
            reresolve_s: None,
            lost_since_us: None,
            source_id,
            samples: Vec::new(),
            stamps: Vec::new(),
        })
    }

    /// The first stream matching `prop=value` (and, once chosen, of `source_id`), checked
    /// against the bounds before its inlet is allocated.
    fn connect(
        lsl: &Lsl,
        prop: &str,
        value: &str,
        timeout_s: f64,
        source_id: Option<&str>,
    ) -> Result<Inlet, SourceError> {
        let query = format!("{prop}={value}");
        let found = lsl
            .resolve(prop, value, timeout_s)
            .map_err(|e| live(&query, &e))?;
        let Some(info) = found
            .into_iter()
            .find(|i| source_id.is_none_or(|id| id.is_empty() || i.source_id() == id))
        else {
            let which = source_id.map_or(String::new(), |id| format!(" with source_id {id:?}"));
            return Err(SourceError::Live {
                stream: query,
                detail: format!("no LSL stream{which} found within {timeout_s} s"),
            });
        };
        if info.n_channels() == 0 || info.n_channels() > MAX_CHANNELS {
            return Err(SourceError::Live {
                stream: query,
                detail: format!(
                    "advertises {} channels (EEG here has 1 to {MAX_CHANNELS}); not opened",
                    info.n_channels()
                ),
            });
        }
        let rate_hz = info.nominal_srate_hz();
        if rate_hz.is_finite() && rate_hz > MAX_SFREQ_HZ {
            return Err(SourceError::Live {
                stream: query,
                detail: format!("advertises {rate_hz} Hz (at most {MAX_SFREQ_HZ} Hz); not opened"),
            });
        }
        if !info.channel_format().is_numeric() {
            return Err(SourceError::Live {
                stream: query,
                detail: format!(
                    "channel format {:?} is not numeric; EEG needs numbers",
                    info.channel_format()
                ),
            });
        }
        Inlet::open(lsl, &info, BUFFER_S, timeout_s).map_err(|e| live(&query, &e))
    }

    /// The LSL clock (`local_clock`, s) mapped onto the server clock in use.
    pub fn clock_map(&self) -> &ClockMap {
        &self.clock
    }

    /// Re-measure the clocks when due; the note to pass on.
    fn clock_note(&mut self) -> Option<SourceNote> {
        let now_us = self.clock.server().now_us();
        if self.clock_at_us != i64::MIN
            && ((now_us - self.clock_at_us) as f64) < CLOCK_EVERY_S * 1e6
        {
            return None;
        }
        self.clock_at_us = now_us;
        self.clock.measure();
        let best = self.clock.best();
        // Returns at once after the first estimate; before that, unknown.
        let time_correction_s = self.inlet.time_correction(0.0).ok();
        Some(SourceNote::Clock {
            at_server_us: best.at_server_us,
            source_minus_server_s: best.offset_us / 1e6,
            uncertainty_s: best.uncertainty_us / 1e6,
            time_correction_s,
        })
    }

    /// While lost: one short re-resolve attempt. `Ok(true)` once the stream is back.
    fn try_reopen(&mut self, lost_us: i64, now_us: i64) -> Result<bool, SourceError> {
        let pinned = Some(self.source_id.as_str());
        match Self::connect(
            &self.lsl,
            &self.prop,
            &self.value,
            RERESOLVE_ATTEMPT_S,
            pinned,
        ) {
            Ok(inlet) if inlet.info().nominal_srate_hz() != self.info.sfreq_hz => {
                Err(SourceError::Live {
                    stream: self.info.name.clone(),
                    detail: format!(
                        "came back at {} Hz instead of {} Hz",
                        inlet.info().nominal_srate_hz(),
                        self.info.sfreq_hz
                    ),
                })
            }
            Ok(inlet) if inlet.info().n_channels() != self.info.n_channels => {
                Err(SourceError::Live {
                    stream: self.info.name.clone(),
                    detail: format!(
                        "came back with {} channels instead of {}",
                        inlet.info().n_channels(),
                        self.info.n_channels
                    ),
                })
            }
            Ok(inlet) => {
                self.inlet = inlet;
                // A new outlet has a new clock offset: measure now.
                self.clock_at_us = i64::MIN;
                Ok(true)
            }
            Err(e) => {
                let away_s = (now_us - lost_us) as f64 / 1e6;
                match self.reresolve_s {
                    Some(limit) if away_s > limit => Err(SourceError::Live {
                        stream: self.info.name.clone(),
                        detail: format!("lost and not back within {limit} s: {e}"),
                    }),
                    _ => Ok(false),
                }
            }
        }
    }
}

impl Source for LslSource {
    fn info(&self) -> &StreamInfo {
        &self.info
    }

    fn next_chunk(&mut self) -> Result<Option<Chunk>, SourceError> {
        self.samples.clear();
        self.stamps.clear();
        let mut markers = Vec::new();
        let mut notes = Vec::new();
        if let Some(lost_us) = self.lost_since_us {
            let now_us = self.clock.server().now_us();
            if !self.try_reopen(lost_us, now_us)? {
                return Ok(Some(Chunk::default()));
            }
            self.lost_since_us = None;
            let now_us = self.clock.server().now_us();
            let away_s = (now_us - lost_us) as f64 / 1e6;
            notes.push(SourceNote::Back {
                t_us: now_us,
                away_s,
            });
            markers.push(Marker {
                t_us: now_us,
                text: format!("lsl stream back after {away_s:.1} s (re-resolved)"),
            });
        }
        notes.extend(self.clock_note());
        match self
            .inlet
            .pull_chunk(&mut self.samples, &mut self.stamps, 4096, PULL_TIMEOUT_S)
        {
            Ok(_) => {}
            Err(LslError::Lost { .. }) => {
                let now_us = self.clock.server().now_us();
                self.lost_since_us = Some(now_us);
                notes.push(SourceNote::Lost { t_us: now_us });
                markers.push(Marker {
                    t_us: now_us,
                    text: "lsl stream lost".into(),
                });
            }
            Err(e) => return Err(live(&self.info.name, &e)),
        }
        // One mapping per chunk, so frames of a chunk keep their exact spacing.
        let offset_us = self.clock.best().offset_us;
        let t_us = self
            .stamps
            .iter()
            .map(|&t| (t * 1e6 - offset_us).round() as i64)
            .collect();
        Ok(Some(Chunk {
            frames: std::mem::take(&mut self.samples),
            t_us,
            markers,
            notes,
        }))
    }
}
