//! Label maps: one class name a line, index 0 first (the background class, "???" in the OIDv4
//! map beside the SSD model).

use std::path::Path;

use super::PerceptionError;

/// Parse a label map: one name a line, surrounding whitespace trimmed; trailing blank lines are
/// not classes, blank lines inside are (an unnamed class keeps its index).
pub fn parse(text: &str) -> Vec<String> {
    let mut labels: Vec<String> = text.lines().map(|l| l.trim().to_owned()).collect();
    while labels.last().is_some_and(String::is_empty) {
        labels.pop();
    }
    labels
}

/// Read and [`parse`] the label map at `path`.
pub fn read(path: &Path) -> Result<Vec<String>, PerceptionError> {
    let text = std::fs::read_to_string(path).map_err(|source| PerceptionError::LabelsRead {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(parse(&text))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trailing_blanks_dropped_inner_kept() {
        assert_eq!(parse("???\nCat\n\nDog \r\n\n\n"), ["???", "Cat", "", "Dog"]);
        assert!(parse("").is_empty());
    }
}
