//! What the page's URL means: which page to mount, the experimenter token, the participant
//! pairing code, the websocket URL.

/// The two pages the one `index.html` can become.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Page {
    Participant,
    Experimenter,
}

impl Page {
    /// `/` and `/participant` are the participant page, `/experimenter` the dashboard; a trailing
    /// slash or `index.html` is tolerated. Anything else is `None`.
    pub fn from_pathname(pathname: &str) -> Option<Page> {
        let path = pathname.strip_suffix("index.html").unwrap_or(pathname);
        match path.trim_end_matches('/') {
            "" | "/participant" => Some(Page::Participant),
            "/experimenter" => Some(Page::Experimenter),
            _ => None,
        }
    }

    /// The value of `document.body.dataset.page`.
    pub fn dataset_value(self) -> &'static str {
        match self {
            Page::Participant => "participant",
            Page::Experimenter => "experimenter",
        }
    }
}

/// The `token` parameter of a URL fragment such as `#token=abc` (with or without the `#`, among
/// other `&`-separated parameters, percent-encoded or not).
pub fn token_from_fragment(fragment: &str) -> Option<String> {
    param_from_fragment(fragment, "token")
}

/// The `pair` parameter of the participant URL's fragment (`#pair=CODE`): the code that makes
/// this page the participant page the server follows.
pub fn pair_from_fragment(fragment: &str) -> Option<String> {
    param_from_fragment(fragment, "pair")
}

/// The non-empty value of `key` in a fragment of `&`-separated `key=value` parameters.
fn param_from_fragment(fragment: &str, key: &str) -> Option<String> {
    let fragment = fragment.strip_prefix('#').unwrap_or(fragment);
    fragment
        .split('&')
        .filter_map(|pair| pair.split_once('='))
        .find(|(k, _)| *k == key)
        .map(|(_, value)| percent_decode(value))
        .filter(|value| !value.is_empty())
}

/// Decode `%XX` escapes (and `+` as space); malformed escapes are kept as they are.
pub fn percent_decode(s: &str) -> String {
    let bytes = s.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        match bytes[i] {
            b'%' if i + 2 < bytes.len() => {
                let hex = std::str::from_utf8(&bytes[i + 1..i + 3]).ok();
                match hex.and_then(|h| u8::from_str_radix(h, 16).ok()) {
                    Some(b) => {
                        out.push(b);
                        i += 3;
                        continue;
                    }
                    None => out.push(b'%'),
                }
            }
            b'+' => out.push(b' '),
            b => out.push(b),
        }
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// The websocket URL on the page's own host: `ws://` for an `http:` page, `wss://` for `https:`.
pub fn ws_url(page_protocol: &str, host: &str) -> String {
    let scheme = if page_protocol == "https:" {
        "wss"
    } else {
        "ws"
    };
    format!("{scheme}://{host}{}", noir_protocol::WS_PATH)
}

/// The photodiode test pattern a participant URL asks for:
/// `?pattern=flicker&freqs=6,7.5,8.57,10&mode=square|sine&seconds=10`.
#[derive(Debug, Clone, PartialEq)]
pub struct PatternSpec {
    /// One frequency fills the window; two to four go to the quadrants in reading order.
    pub freqs_hz: Vec<f64>,
    pub mode: noir_protocol::stimulus::FlickerMode,
    pub seconds: f64,
}

impl PatternSpec {
    /// `None` when the query asks for no pattern; `Err` names the bad parameter.
    pub fn from_query(query: &str) -> Option<Result<PatternSpec, String>> {
        let query = query.strip_prefix('?').unwrap_or(query);
        let params: Vec<(String, String)> = query
            .split('&')
            .filter_map(|pair| pair.split_once('='))
            .map(|(k, v)| (percent_decode(k), percent_decode(v)))
            .collect();
        let get = |key: &str| {
            params
                .iter()
                .find(|(k, _)| k == key)
                .map(|(_, v)| v.as_str())
        };
        let pattern = get("pattern")?;
        Some(Self::parse(
            pattern,
            get("freqs"),
            get("mode"),
            get("seconds"),
        ))
    }

    fn parse(
        pattern: &str,
        freqs: Option<&str>,
        mode: Option<&str>,
        seconds: Option<&str>,
    ) -> Result<PatternSpec, String> {
        use noir_protocol::stimulus::FlickerMode;
        if pattern != "flicker" {
            return Err(format!(
                "pattern={pattern:?}: the only pattern is \"flicker\""
            ));
        }
        let freqs = freqs.unwrap_or("6,7.5,8.57,10");
        let mut freqs_hz = Vec::new();
        for part in freqs.split(',') {
            match part.trim().parse::<f64>() {
                Ok(f) if f.is_finite() && f > 0.0 => freqs_hz.push(f),
                _ => return Err(format!("freqs: {part:?} is not a positive frequency in Hz")),
            }
        }
        if freqs_hz.is_empty() || freqs_hz.len() > 4 {
            return Err(format!(
                "freqs: {} frequencies given; the pattern shows 1 to 4",
                freqs_hz.len()
            ));
        }
        let mode = match mode.unwrap_or("square") {
            "square" => FlickerMode::Square,
            "sine" => FlickerMode::Sine,
            other => return Err(format!("mode={other:?}: use square or sine")),
        };
        let seconds = match seconds.unwrap_or("10").parse::<f64>() {
            Ok(s) if s.is_finite() && s > 0.0 && s <= 600.0 => s,
            _ => {
                return Err(format!(
                    "seconds={:?}: give a duration in (0, 600] s",
                    seconds.unwrap_or_default()
                ));
            }
        };
        Ok(PatternSpec {
            freqs_hz,
            mode,
            seconds,
        })
    }

    /// Grid columns and rows: one cell for one frequency, else 2 × 2.
    pub fn grid(&self) -> (u32, u32) {
        if self.freqs_hz.len() == 1 {
            (1, 1)
        } else {
            (2, 2)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pathnames_choose_the_page() {
        for path in ["/", "", "/participant", "/participant/", "/index.html"] {
            assert_eq!(Page::from_pathname(path), Some(Page::Participant), "{path}");
        }
        for path in [
            "/experimenter",
            "/experimenter/",
            "/experimenter/index.html",
        ] {
            assert_eq!(
                Page::from_pathname(path),
                Some(Page::Experimenter),
                "{path}"
            );
        }
        assert_eq!(Page::from_pathname("/admin"), None);
        assert_eq!(Page::Experimenter.dataset_value(), "experimenter");
    }

    #[test]
    fn token_comes_from_the_fragment() {
        assert_eq!(
            token_from_fragment("#token=abc123").as_deref(),
            Some("abc123")
        );
        assert_eq!(
            token_from_fragment("x=1&token=a%2Fb").as_deref(),
            Some("a/b")
        );
        assert_eq!(token_from_fragment("#token="), None);
        assert_eq!(token_from_fragment(""), None);
        assert_eq!(token_from_fragment("#tokens=abc"), None);
        assert_eq!(pair_from_fragment("#pair=c0de").as_deref(), Some("c0de"));
        assert_eq!(pair_from_fragment("#token=abc"), None);
    }

    #[test]
    fn percent_decoding_tolerates_garbage() {
        assert_eq!(percent_decode("a%20b+c"), "a b c");
        assert_eq!(percent_decode("100%"), "100%");
        assert_eq!(percent_decode("%zz%4"), "%zz%4");
        assert_eq!(percent_decode("%C3%A9"), "é");
    }

    #[test]
    fn websocket_url_matches_the_page() {
        assert_eq!(ws_url("http:", "127.0.0.1:8080"), "ws://127.0.0.1:8080/ws");
        assert_eq!(ws_url("https:", "lab.example"), "wss://lab.example/ws");
    }

    #[test]
    fn pattern_query() {
        use noir_protocol::stimulus::FlickerMode;
        assert_eq!(PatternSpec::from_query(""), None);
        assert_eq!(PatternSpec::from_query("?foo=1"), None);
        let spec =
            PatternSpec::from_query("?pattern=flicker&freqs=6,7.5,8.57,10&mode=sine&seconds=10")
                .unwrap()
                .unwrap();
        assert_eq!(spec.freqs_hz, [6.0, 7.5, 8.57, 10.0]);
        assert_eq!(
            (spec.mode, spec.seconds, spec.grid()),
            (FlickerMode::Sine, 10.0, (2, 2))
        );
        let one = PatternSpec::from_query("pattern=flicker&freqs=12")
            .unwrap()
            .unwrap();
        assert_eq!((one.grid(), one.mode), ((1, 1), FlickerMode::Square));
        let err = PatternSpec::from_query("?pattern=flicker&freqs=6,x")
            .unwrap()
            .unwrap_err();
        assert!(err.contains("\"x\""), "{err}");
        assert!(
            PatternSpec::from_query("?pattern=flicker&mode=saw")
                .unwrap()
                .is_err()
        );
        assert!(
            PatternSpec::from_query("?pattern=flicker&freqs=1,2,3,4,5")
                .unwrap()
                .is_err()
        );
        assert!(
            PatternSpec::from_query("?pattern=flicker&seconds=-1")
                .unwrap()
                .is_err()
        );
    }
}
