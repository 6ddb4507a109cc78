//! The XML that XDF files and LSL streams carry (file and stream headers, footers) as a small
//! element tree, parsed by quick-xml. Fields are found by their path from the root
//! (`desc/channels/channel/label`), never by searching the text, so a `<label>` under
//! `<desc><fiducials>` or a `<name>` inside `<desc>` is not mistaken for a channel's or the
//! stream's.

use quick_xml::events::Event;
use thiserror::Error;

/// Why a piece of XML could not be parsed; `position` is the byte offset in the XML text.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("malformed XML at byte {position}: {detail}")]
pub struct XmlError {
    pub position: u64,
    pub detail: String,
}

/// One element: its name, its text (character data, entities resolved, CDATA included; the
/// text of its children is theirs), and its child elements in document order. Attributes are
/// not kept: XDF and LSL put everything in elements.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Element {
    pub name: String,
    pub text: String,
    pub children: Vec<Element>,
}

impl Element {
    /// The root element of `xml` (the declaration, comments and processing instructions are
    /// skipped). Unbalanced or mismatched tags, unknown entities, a second root and a document
    /// without one are errors.
    pub fn parse(xml: &str) -> Result<Self, XmlError> {
        let mut reader = quick_xml::Reader::from_str(xml);
        let err = |reader: &quick_xml::Reader<&[u8]>, detail: String| XmlError {
            position: reader.error_position(),
            detail,
        };
        // The open elements, innermost last; finished roots go to `root`.
        let mut open: Vec<Element> = Vec::new();
        let mut root: Option<Element> = None;
        loop {
            let event = reader
                .read_event()
                .map_err(|e| err(&reader, e.to_string()))?;
            let text = match &event {
                Event::Start(e) | Event::Empty(e) => {
                    if root.is_some() && open.is_empty() {
                        return Err(err(&reader, "a second root element".into()));
                    }
                    let name = String::from_utf8_lossy(e.name().as_ref()).into_owned();
                    open.push(Self {
                        name,
                        ..Self::default()
                    });
                    if matches!(event, Event::Empty(_)) {
                        close(&mut open, &mut root);
                    }
                    continue;
                }
                Event::End(_) => {
                    // quick-xml checks that the end tag names the open element.
                    close(&mut open, &mut root);
                    continue;
                }
                Event::Text(t) => t
                    .xml_content()
                    .map_err(|e| err(&reader, e.to_string()))?
                    .into_owned(),
                Event::CData(t) => t
                    .xml_content()
                    .map_err(|e| err(&reader, e.to_string()))?
                    .into_owned(),
                Event::GeneralRef(r) => {
                    let name = r.decode().map_err(|e| err(&reader, e.to_string()))?;
                    quick_xml::escape::unescape(&format!("&{name};"))
                        .map_err(|e| err(&reader, e.to_string()))?
                        .into_owned()
                }
                Event::Eof => break,
                Event::Comment(_) | Event::Decl(_) | Event::PI(_) | Event::DocType(_) => continue,
            };
            match open.last_mut() {
                Some(element) => element.text.push_str(&text),
                None if text.trim().is_empty() => {}
                None => return Err(err(&reader, "text outside the root element".into())),
            }
        }
        if let Some(element) = open.last() {
            return Err(err(&reader, format!("<{}> is never closed", element.name)));
        }
        root.ok_or_else(|| err(&reader, "no root element".into()))
    }

    /// The first child element called `name`.
    pub fn child(&self, name: &str) -> Option<&Self> {
        self.children.iter().find(|c| c.name == name)
    }

    /// Every child element called `name`, in order.
    pub fn children_named<'a>(&'a self, name: &'a str) -> impl Iterator<Item = &'a Self> + 'a {
        self.children.iter().filter(move |c| c.name == name)
    }

    /// The element at `path` below this one (each step the first child of that name).
    pub fn at(&self, path: &[&str]) -> Option<&Self> {
        path.iter().try_fold(self, |e, name| e.child(name))
    }

    /// The text at `path`, trimmed (surrounding whitespace in XDF metadata is layout, not
    /// content); `None` when there is no such element.
    pub fn text_at(&self, path: &[&str]) -> Option<&str> {
        self.at(path).map(|e| e.text.trim())
    }
}

/// Close the innermost open element: into its parent, or as the root.
fn close(open: &mut Vec<Element>, root: &mut Option<Element>) {
    if let Some(done) = open.pop() {
        match open.last_mut() {
            Some(parent) => parent.children.push(done),
            None => *root = Some(done),
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn paths_entities_and_cdata() {
        let xml = "<?xml version=\"1.0\"?><!-- c --><info><name> a&amp;b&#60;&lt; </name>\
                   <desc><x><![CDATA[<raw>]]></x><empty/></desc></info>";
        let root = Element::parse(xml).unwrap();
        assert_eq!(root.name, "info");
        assert_eq!(root.text_at(&["name"]), Some("a&b<<"));
        assert_eq!(root.text_at(&["desc", "x"]), Some("<raw>"));
        assert_eq!(root.text_at(&["desc", "empty"]), Some(""));
        assert_eq!(root.text_at(&["desc", "missing"]), None);
    }

    #[test]
    fn malformed_xml_is_refused_with_a_position() {
        for bad in [
            "<info><name>x</info>",
            "<info><name>x</name>",
            "<a/><b/>",
            "",
            "<a>&bogus;</a>",
        ] {
            let err = Element::parse(bad).unwrap_err();
            assert!(
                err.to_string().contains("malformed XML at byte"),
                "{bad}: {err}"
            );
        }
    }
}
