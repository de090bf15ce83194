//! A small element tree read with quick-xml, keeping the byte offset of
//! every element and attribute so that later checks can report the line and
//! column of what is wrong.
//!
//! RRV scenes are small (the largest 2007 output is a few megabytes) and the
//! reader needs to look ahead (a `head` is read before the `body` that uses
//! it, and a `file=` target may be read in the middle), so a tree is simpler
//! than a streaming expansion and costs little. Comments, processing
//! instructions, the XML declaration and any `<!DOCTYPE>` are skipped (a
//! DTD is never fetched); text between elements is ignored, since the
//! format keeps everything in attributes. Characters XML forbids anywhere
//! (NUL and the other C0 controls but tab, newline and carriage return;
//! U+FFFE, U+FFFF) are refused wherever they are, comments included, as
//! they are in attribute values written as character references.
//!
//! Finding a line and column scans the text up to the offset, so it is
//! done only for an error, never for every element.

use super::error::{cut_to, Location, SceneError, SHOWN_DETAIL_CHARS};
use quick_xml::events::{BytesStart, Event};
use quick_xml::Reader;
use std::path::Path;

/// One attribute: its name, unescaped value and where it starts.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct XmlAttribute {
    /// The attribute's name.
    pub name: String,
    /// Its value with entities resolved.
    pub value: String,
    /// Byte offset of the attribute name in the text.
    pub offset: usize,
}

/// One element with its attributes and children, in document order.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct XmlElement {
    /// The element's name.
    pub name: String,
    /// Its attributes in document order.
    pub attributes: Vec<XmlAttribute>,
    /// Child elements in document order.
    pub children: Vec<XmlElement>,
    /// Byte offset of the `<` that opens it.
    pub offset: usize,
}

impl XmlElement {
    /// The attribute called `name`, if present.
    pub fn attribute(&self, name: &str) -> Option<&XmlAttribute> {
        self.attributes.iter().find(|a| a.name == name)
    }
}

/// A document's text with the means to turn byte offsets into line and
/// column for the file it came from.
pub(crate) struct SourceText<'a> {
    /// The text with any byte-order mark removed.
    pub text: &'a str,
    /// The file named in errors.
    pub path: &'a Path,
}

impl SourceText<'_> {
    /// The location (1-based line and column, in characters) of a byte offset.
    pub fn locate(&self, offset: usize) -> Location {
        #[cfg(test)]
        LOCATED.with(|n| n.set(n.get() + 1));
        let offset = offset.min(self.text.len());
        // Step back to a character boundary so slicing cannot panic.
        let mut end = offset;
        while !self.text.is_char_boundary(end) {
            end -= 1;
        }
        let before = &self.text[..end];
        let line = before.bytes().filter(|&b| b == b'\n').count() + 1;
        let line_start = before.rfind('\n').map_or(0, |i| i + 1);
        let column = before[line_start..].chars().count() + 1;
        Location {
            path: self.path.to_owned(),
            line,
            column,
        }
    }
}

#[cfg(test)]
thread_local! {
    /// Locations found on this thread (tests check that a valid file needs none).
    pub(crate) static LOCATED: std::cell::Cell<usize> = const { std::cell::Cell::new(0) };
}

/// True for a character XML 1.0 allows nowhere.
fn is_forbidden(c: char) -> bool {
    matches!(c, '\u{0}'..='\u{8}' | '\u{b}' | '\u{c}' | '\u{e}'..='\u{1f}' | '\u{fffe}' | '\u{ffff}')
}

/// The byte offset and the character of the first forbidden character.
fn forbidden_character(text: &str) -> Option<(usize, char)> {
    // Every forbidden character but two is one byte below 0x20; scan bytes
    // first (this runs over the whole file).
    let bytes = text.as_bytes();
    let control = bytes
        .iter()
        .position(|&b| b < 0x20 && !matches!(b, b'\t' | b'\n' | b'\r'));
    let non_character = text.find(['\u{fffe}', '\u{ffff}']);
    let first = match (control, non_character) {
        (Some(a), Some(b)) => a.min(b),
        (a, b) => a.or(b)?,
    };
    text[first..].chars().next().map(|c| (first, c))
}

/// Removes a UTF-8 byte-order mark.
pub(crate) fn strip_bom(text: &str) -> &str {
    text.strip_prefix('\u{feff}').unwrap_or(text)
}

/// The deepest element nesting accepted. RRV scenes nest a few levels of
/// transforms; the limit keeps recursive expansion (and dropping the tree)
/// far from the stack's end on hostile input.
pub(crate) const MAX_NESTING: usize = 256;

/// Parses `source` into its root element.
pub(crate) fn parse_tree(source: &SourceText<'_>) -> Result<XmlElement, SceneError> {
    if let Some((offset, c)) = forbidden_character(source.text) {
        return Err(SceneError::NotXml {
            at: source.locate(offset),
            detail: format!("character U+{:04X} is not allowed in XML", c as u32),
        });
    }
    let mut reader = Reader::from_str(source.text);
    let config = reader.config_mut();
    config.check_end_names = true;
    config.expand_empty_elements = false;
    // No trimming: every byte then belongs to some event, so the position
    // before an event is where that event starts.
    config.trim_text(false);

    let mut stack: Vec<XmlElement> = Vec::new();
    let mut root: Option<XmlElement> = None;
    loop {
        let event_start = reader.buffer_position() as usize;
        let event = match reader.read_event() {
            Ok(event) => event,
            Err(error) => return Err(xml_error(source, &reader, &stack, error)),
        };
        match event {
            Event::Start(start) => {
                if root.is_some() && stack.is_empty() {
                    return Err(SceneError::NotXml {
                        at: source.locate(event_start),
                        detail: "a second root element after the first".into(),
                    });
                }
                if stack.len() >= MAX_NESTING {
                    return Err(SceneError::NotXml {
                        at: source.locate(event_start),
                        detail: format!("elements nested more than {MAX_NESTING} deep"),
                    });
                }
                let element = element_of(source, &start, event_start)?;
                stack.push(element);
            }
            Event::Empty(start) => {
                if root.is_some() && stack.is_empty() {
                    return Err(SceneError::NotXml {
                        at: source.locate(event_start),
                        detail: "a second root element after the first".into(),
                    });
                }
                let element = element_of(source, &start, event_start)?;
                match stack.last_mut() {
                    Some(parent) => parent.children.push(element),
                    None => root = Some(element),
                }
            }
            Event::End(_) => {
                // check_end_names guarantees a matching open element.
                let Some(element) = stack.pop() else {
                    return Err(SceneError::NotXml {
                        at: source.locate(event_start),
                        detail: "a closing tag with no opening tag".into(),
                    });
                };
                match stack.last_mut() {
                    Some(parent) => parent.children.push(element),
                    None => root = Some(element),
                }
            }
            Event::Text(text) => {
                if stack.is_empty() && !text.iter().all(u8::is_ascii_whitespace) {
                    return Err(SceneError::NotXml {
                        at: source.locate(event_start),
                        detail: "text outside any element".into(),
                    });
                }
            }
            Event::CData(_) | Event::GeneralRef(_) => {
                if stack.is_empty() {
                    return Err(SceneError::NotXml {
                        at: source.locate(event_start),
                        detail: "text outside any element".into(),
                    });
                }
            }
            Event::Comment(_) | Event::Decl(_) | Event::PI(_) | Event::DocType(_) => {}
            Event::Eof => break,
        }
    }
    if let Some(open) = stack.last() {
        return Err(SceneError::Truncated {
            at: source.locate(source.text.len()),
            detail: format!(
                "the file ends inside <{}> opened at line {}",
                cut_to(&open.name, SHOWN_DETAIL_CHARS),
                source.locate(open.offset).line
            ),
        });
    }
    root.ok_or_else(|| SceneError::NotXml {
        at: source.locate(0),
        detail: "no XML element found".into(),
    })
}

/// Converts a quick-xml error into a scene error at the reader's position.
fn xml_error(
    source: &SourceText<'_>,
    reader: &Reader<&[u8]>,
    stack: &[XmlElement],
    error: quick_xml::Error,
) -> SceneError {
    let at = source.locate(reader.error_position() as usize);
    // quick-xml's messages quote names from the file, which may be huge.
    let detail = |text: String| cut_to(&text, SHOWN_DETAIL_CHARS);
    match error {
        quick_xml::Error::Syntax(syntax) => SceneError::Truncated {
            at,
            detail: detail(syntax.to_string()),
        },
        quick_xml::Error::IllFormed(quick_xml::errors::IllFormedError::MissingEndTag(name)) => {
            SceneError::Truncated {
                at: source.locate(source.text.len()),
                detail: detail(format!("the file ends inside <{name}>")),
            }
        }
        other => {
            let context = stack
                .last()
                .map(|e| format!(" (inside <{}>)", e.name))
                .unwrap_or_default();
            SceneError::NotXml {
                at,
                detail: detail(format!("{other}{context}")),
            }
        }
    }
}

/// Builds an element (without children) from a start tag.
fn element_of(
    source: &SourceText<'_>,
    start: &BytesStart<'_>,
    offset: usize,
) -> Result<XmlElement, SceneError> {
    let name = String::from_utf8_lossy(start.name().as_ref()).into_owned();
    let raw = start.attributes_raw();
    // Attribute offsets: the raw attribute bytes follow the name inside the tag.
    let raw_start = offset + 1 + start.name().as_ref().len();
    let mut attributes = Vec::new();
    for attribute in start.attributes() {
        let attribute = attribute.map_err(|e| SceneError::NotXml {
            at: source.locate(offset),
            detail: cut_to(
                &format!("bad attribute in <{name}>: {e}"),
                SHOWN_DETAIL_CHARS,
            ),
        })?;
        let key = String::from_utf8_lossy(attribute.key.as_ref()).into_owned();
        let value = attribute
            .unescape_value()
            .map_err(|e| SceneError::NotXml {
                at: source.locate(offset),
                detail: cut_to(
                    &format!("bad value of attribute {key} in <{name}>: {e}"),
                    SHOWN_DETAIL_CHARS,
                ),
            })?
            .into_owned();
        let within = find_attribute(raw, attribute.key.as_ref()).unwrap_or(0);
        if let Some(c) = value.chars().find(|&c| is_forbidden(c)) {
            return Err(SceneError::NotXml {
                at: source.locate(raw_start + within),
                detail: format!(
                    "attribute {key} of <{name}> holds character U+{:04X}, which XML does not allow",
                    c as u32
                ),
            });
        }
        attributes.push(XmlAttribute {
            name: key,
            value,
            offset: raw_start + within,
        });
    }
    Ok(XmlElement {
        name,
        attributes,
        children: Vec::new(),
        offset,
    })
}

/// Position of attribute `key` in the raw attribute bytes of a tag: the
/// first occurrence of the key preceded by whitespace and followed by
/// optional whitespace and `=`.
fn find_attribute(raw: &[u8], key: &[u8]) -> Option<usize> {
    if key.is_empty() {
        return None;
    }
    let mut from = 0;
    while from + key.len() <= raw.len() {
        let at = from + raw[from..].windows(key.len()).position(|w| w == key)?;
        let before_ok = at == 0 || raw[at - 1].is_ascii_whitespace();
        let after = raw[at + key.len()..]
            .iter()
            .find(|b| !b.is_ascii_whitespace());
        if before_ok && after == Some(&b'=') {
            return Some(at);
        }
        from = at + 1;
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<XmlElement, SceneError> {
        let source = SourceText {
            text,
            path: Path::new("t.xml"),
        };
        parse_tree(&source)
    }

    #[test]
    fn attribute_offsets_point_at_the_attribute_name() {
        let text = "<scene>\n  <vertex  x=\"1\" y='2'/>\n</scene>";
        let root = parse(text).unwrap();
        let vertex = &root.children[0];
        assert_eq!(vertex.name, "vertex");
        let y = vertex.attribute("y").unwrap();
        assert_eq!(&text[y.offset..y.offset + 1], "y");
        let source = SourceText {
            text,
            path: Path::new("t.xml"),
        };
        let at = source.locate(y.offset);
        assert_eq!((at.line, at.column), (2, 18));
    }

    #[test]
    fn columns_count_characters_not_bytes() {
        let source = SourceText {
            text: "<a ž=\"1\" b=\"2\"/>",
            path: Path::new("t.xml"),
        };
        // 'b' is the 10th character but the 11th byte.
        let at = source.locate(10);
        assert_eq!((at.line, at.column), (1, 10));
    }

    #[test]
    fn open_elements_at_the_end_are_a_truncation() {
        let error = parse("<scene><head>").unwrap_err();
        assert!(matches!(error, SceneError::Truncated { .. }), "{error}");
    }

    #[test]
    fn characters_xml_forbids_are_refused_where_they_are() {
        let cases = [
            (
                "<scene><!-- a \u{0} in a comment --></scene>",
                (1, 15),
                "U+0000",
            ),
            (
                "<scene>\n<object name=\"a\u{7}b\"/></scene>",
                (2, 16),
                "U+0007",
            ),
            (
                "<scene>\n <object name=\"a&#1;b\"/></scene>",
                (2, 10),
                "U+0001",
            ),
            ("<scene>\u{ffff}</scene>", (1, 8), "U+FFFF"),
        ];
        for (text, (line, column), what) in cases {
            let error = parse(text).unwrap_err();
            let SceneError::NotXml { at, detail } = &error else {
                panic!("{text:?}: {error}");
            };
            assert_eq!((at.line, at.column), (line, column), "{text:?}: {error}");
            assert!(detail.contains(what), "{text:?}: {error}");
        }
        // Tab, newline and carriage return are allowed.
        assert!(parse("<scene>\t\r\n</scene>").is_ok());
    }

    #[test]
    fn plain_text_is_not_xml() {
        let error = parse("this is not a scene").unwrap_err();
        assert!(matches!(error, SceneError::NotXml { .. }), "{error}");
    }
}
