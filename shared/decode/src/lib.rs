//! NOIR signal processing and decoders: pure and synchronous (no async runtime, no I/O), so the
//! same code runs in the server, in tests over recorded EEG, and in the browser (wasm32).
//!
//! Arrays are channel-major: a `(n_channels, n_samples)` block is `n_channels` contiguous runs
//! of `n_samples` values.

pub mod filter;

pub use filter::{Band, FilterError, Sos, StreamingFilter};
pub mod ssvep;

pub use ssvep::{CcaConfig, CcaPlan, FbccaConfig, FbccaPlan, SsvepError};
pub mod emg;

pub use emg::{EmgError, FittedClench, window_score};
pub mod channels;
pub mod folds;
pub mod gev;
pub mod mi;
pub mod trca;

pub use channels::ChannelError;
pub use folds::FoldError;
pub use mi::{FittedMi, MiConfig, MiError, MiMethod};
pub use trca::{FittedTrca, TrcaConfig, TrcaError, TrcaWindow, TrcaWindowConfig};
pub mod stopping;
pub use stopping::{
    Decision, FittedStopping, Stopper, StoppingCalibration, StoppingError, StoppingSchedule,
    WindowScorer,
};
