//! Channel units as sources state them, carried from the source to every file written.
//!
//! A unit is a string per channel, `""` when the source states none. Voltage units are
//! recognised in the spellings EDF (`uV`), LSL / XDF (`microvolts`) and our own npz metadata
//! (`V`) use and written in the XDF spelling ([`normalise`]); anything else is kept as stated.
//! Nothing here guesses: a channel without a unit stays without one, and a consumer that needs
//! a scale (BIDS export) refuses it unless told what to assume.

/// A voltage unit, the only kind EEG channels are exported in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VoltageUnit {
    Volts,
    Millivolts,
    Microvolts,
    Nanovolts,
}

impl VoltageUnit {
    /// `V`, `mV`, `uV` / `µV` / `μV`, `nV` (and their lower case, except that `MV`, `UV`, `NV`
    /// are refused as ambiguous), or the words `volt(s)`, `millivolt(s)`, `microvolt(s)`,
    /// `nanovolt(s)` in any case; surrounding whitespace is ignored.
    pub fn parse(unit: &str) -> Option<Self> {
        let unit = unit.trim();
        let symbol = match unit {
            "V" | "v" => Some(Self::Volts),
            "mV" | "mv" => Some(Self::Millivolts),
            // U+00B5 MICRO SIGN and U+03BC GREEK SMALL LETTER MU are both used for micro.
            "uV" | "uv" | "\u{b5}V" | "\u{b5}v" | "\u{3bc}V" | "\u{3bc}v" => Some(Self::Microvolts),
            "nV" | "nv" => Some(Self::Nanovolts),
            _ => None,
        };
        symbol.or_else(|| match unit.to_ascii_lowercase().as_str() {
            "volt" | "volts" => Some(Self::Volts),
            "millivolt" | "millivolts" => Some(Self::Millivolts),
            "microvolt" | "microvolts" => Some(Self::Microvolts),
            "nanovolt" | "nanovolts" => Some(Self::Nanovolts),
            _ => None,
        })
    }

    /// Volts in one of this unit.
    pub fn volts_per_unit(self) -> f64 {
        match self {
            Self::Volts => 1.0,
            Self::Millivolts => 1e-3,
            Self::Microvolts => 1e-6,
            Self::Nanovolts => 1e-9,
        }
    }

    /// Microvolts in one of this unit (what EDF and BIDS hold).
    pub fn microvolts_per_unit(self) -> f64 {
        match self {
            Self::Volts => 1e6,
            Self::Millivolts => 1e3,
            Self::Microvolts => 1.0,
            Self::Nanovolts => 1e-3,
        }
    }

    /// The XDF / LSL spelling (`desc/channels/channel/unit`), e.g. `microvolts`.
    pub fn xdf_name(self) -> &'static str {
        match self {
            Self::Volts => "volts",
            Self::Millivolts => "millivolts",
            Self::Microvolts => "microvolts",
            Self::Nanovolts => "nanovolts",
        }
    }
}

/// `unit` in the XDF spelling when it is a voltage unit, else as stated (trimmed); `""` stays
/// `""` (not stated).
pub fn normalise(unit: &str) -> String {
    VoltageUnit::parse(unit).map_or_else(|| unit.trim().to_owned(), |u| u.xdf_name().to_owned())
}

/// The unit of every one of `n_channels` channels of a source that states one for all.
pub fn uniform(unit: &str, n_channels: usize) -> Vec<String> {
    vec![normalise(unit); n_channels]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spellings_of_sources_are_recognised() {
        for (s, want) in [
            ("V", VoltageUnit::Volts),
            (" volts ", VoltageUnit::Volts),
            ("mV", VoltageUnit::Millivolts),
            ("uV", VoltageUnit::Microvolts),
            ("\u{b5}V", VoltageUnit::Microvolts),
            ("\u{3bc}V", VoltageUnit::Microvolts),
            ("Microvolts", VoltageUnit::Microvolts),
            ("nanovolt", VoltageUnit::Nanovolts),
        ] {
            assert_eq!(VoltageUnit::parse(s), Some(want), "{s}");
        }
        for s in [
            "",
            "MV",
            "UV",
            "counts",
            "file units (amplitude scale unknown)",
        ] {
            assert_eq!(VoltageUnit::parse(s), None, "{s}");
        }
        assert_eq!(normalise("uV"), "microvolts");
        assert_eq!(normalise(" counts "), "counts");
        assert_eq!(normalise(""), "");
        assert_eq!(VoltageUnit::Millivolts.microvolts_per_unit(), 1e3);
    }
}
