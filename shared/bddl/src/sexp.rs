//! Tokens and S-expressions with source positions: the syntax layer under the BDDL grammar.

use crate::error::ErrorKind;

/// A 1-based source position; `column` counts characters.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Pos {
    pub line: u32,
    pub column: u32,
}

/// A symbol or a parenthesised list, borrowing the source text.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Sexp<'a> {
    Symbol {
        text: &'a str,
        at: Pos,
    },
    List {
        items: Vec<Sexp<'a>>,
        /// Position of the `(`.
        open: Pos,
        /// Position of the matching `)`.
        close: Pos,
    },
}

impl<'a> Sexp<'a> {
    pub fn pos(&self) -> Pos {
        match self {
            Sexp::Symbol { at, .. } => *at,
            Sexp::List { open, .. } => *open,
        }
    }

    pub fn symbol(&self) -> Option<&'a str> {
        match self {
            Sexp::Symbol { text, .. } => Some(text),
            Sexp::List { .. } => None,
        }
    }

    /// How the token reads in an error message.
    pub fn describe(&self) -> String {
        match self {
            Sexp::Symbol { text, .. } => format!("`{text}`"),
            Sexp::List { items, .. } => match items.first() {
                Some(Sexp::Symbol { text, .. }) => format!("a list `({text} ...)`"),
                Some(Sexp::List { .. }) => "a list `((...) ...)`".to_owned(),
                None => "an empty list `()`".to_owned(),
            },
        }
    }
}

/// Deepest list nesting accepted: the grammar recurses per level, so this bounds stack use on
/// hostile input (real definitions nest about 10 deep).
pub(crate) const MAX_DEPTH: usize = 256;

/// A syntax error before the tree exists: where and what.
pub(crate) type Located = (Pos, ErrorKind);

/// Reads every top-level S-expression of `text`. `;` starts a comment to the end of the line
/// (anywhere, as in the reference parser, which strips `;.*$` before tokenising).
pub(crate) fn read(text: &str) -> Result<Vec<Sexp<'_>>, Located> {
    // Each open list: its `(` position and the items read so far.
    let mut stack: Vec<(Pos, Vec<Sexp<'_>>)> = Vec::new();
    let mut top: Vec<Sexp<'_>> = Vec::new();
    let mut line = 1u32;
    let mut column = 1u32;
    let mut chars = text.char_indices().peekable();
    while let Some((start, c)) = chars.next() {
        let at = Pos { line, column };
        match c {
            '\n' => {
                line += 1;
                column = 1;
                continue;
            }
            ';' => {
                // Skip to the newline, which the loop then counts.
                while chars.next_if(|&(_, c)| c != '\n').is_some() {}
                continue;
            }
            '(' if stack.len() >= MAX_DEPTH => {
                return Err((
                    at,
                    ErrorKind::Unexpected {
                        expected: format!("at most {MAX_DEPTH} nested lists"),
                        found: "a deeper `(`".to_owned(),
                    },
                ));
            }
            '(' => stack.push((at, Vec::new())),
            ')' => {
                let Some((open, items)) = stack.pop() else {
                    return Err((
                        at,
                        ErrorKind::UnbalancedParens {
                            expected: "end of input (no `(` is open)".to_owned(),
                            found: "`)`".to_owned(),
                        },
                    ));
                };
                let list = Sexp::List {
                    items,
                    open,
                    close: at,
                };
                match stack.last_mut() {
                    Some((_, parent)) => parent.push(list),
                    None => top.push(list),
                }
            }
            c if c.is_whitespace() => {}
            _ => {
                let mut end = start + c.len_utf8();
                let mut n_chars = 1u32;
                while let Some(&(i, c)) = chars.peek() {
                    if c.is_whitespace() || matches!(c, '(' | ')' | ';') {
                        break;
                    }
                    end = i + c.len_utf8();
                    n_chars += 1;
                    chars.next();
                }
                let symbol = Sexp::Symbol {
                    text: &text[start..end],
                    at,
                };
                match stack.last_mut() {
                    Some((_, parent)) => parent.push(symbol),
                    None => top.push(symbol),
                }
                column += n_chars;
                continue;
            }
        }
        column += 1;
    }
    // The innermost unclosed `(` is the best guess at the one missing its `)`.
    if let Some((open, _)) = stack.pop() {
        return Err((
            open,
            ErrorKind::UnbalancedParens {
                expected: "`)` closing this `(`".to_owned(),
                found: "end of input".to_owned(),
            },
        ));
    }
    Ok(top)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sym<'a>(s: &Sexp<'a>) -> (&'a str, u32, u32) {
        match s {
            Sexp::Symbol { text, at } => (text, at.line, at.column),
            Sexp::List { .. } => ("(list)", 0, 0),
        }
    }

    #[test]
    fn positions_count_lines_columns_and_skip_comments() {
        let tree = read("(a ; (not a list\n\t bc(d))").unwrap();
        assert_eq!(tree.len(), 1);
        let Sexp::List { items, open, close } = &tree[0] else {
            panic!("not a list")
        };
        assert_eq!((open.line, open.column), (1, 1));
        assert_eq!((close.line, close.column), (2, 8));
        assert_eq!(sym(&items[0]), ("a", 1, 2));
        assert_eq!(sym(&items[1]), ("bc", 2, 3));
        let Sexp::List {
            items: inner, open, ..
        } = &items[2]
        else {
            panic!("not a list")
        };
        assert_eq!((open.line, open.column), (2, 5));
        assert_eq!(sym(&inner[0]), ("d", 2, 6));
    }

    #[test]
    fn non_ascii_symbols_advance_one_column_per_character() {
        let tree = read("(é.n.01 x)").unwrap();
        let Sexp::List { items, .. } = &tree[0] else {
            panic!("not a list")
        };
        assert_eq!(sym(&items[0]), ("é.n.01", 1, 2));
        assert_eq!(sym(&items[1]), ("x", 1, 9));
    }
}
