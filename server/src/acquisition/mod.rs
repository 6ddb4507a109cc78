//! EEG acquisition: sources (LSL, file replay, simulation) feed one ring buffer per stream, every
//! sample stamped on the server clock.

pub mod check;
pub mod clock;
pub mod frames;
pub mod lsl;
pub mod lsl_source;
pub mod montage;
pub mod record;
pub mod recorded;
pub mod replay;
pub mod replay_participant;
pub mod ring;
pub mod sim;
