//! A tolerant reader of the Python-literal lists an LLM answers with: `[['on(a, b)', 'under(c, d)'],
//! ['inhand(e)']]`, `['pick(hook)', "pull(red box, hook)"]`.
//!
//! The answer of a small model is often not valid Python: items without quotes (`[pick(hook),
//! place(hook, rack)]`), typographic quotes, text before or after the list, or a list cut off by the
//! token budget. [`read`] takes the first `[` and reads one value from there: quoted strings (single,
//! double or typographic quotes, with backslash escapes), bare items (text up to a comma or a bracket
//! outside parentheses), nested lists. A list cut short keeps the items read completely and says so
//! ([`Reading::truncated`]); nothing here panics on any input.

/// A value of the literal: a string or a list.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Value {
    /// A string item (quoted or bare; bare items are trimmed).
    Str(String),
    /// A list.
    List(Vec<Value>),
}

impl Value {
    /// The strings of a flat list (a string alone is a list of one); nested lists are flattened.
    pub fn strings(&self) -> Vec<String> {
        match self {
            Self::Str(s) => vec![s.clone()],
            Self::List(items) => items.iter().flat_map(Self::strings).collect(),
        }
    }

    /// A list of lists of strings: each inner list's strings; a string item of the outer list is a
    /// list of one. A flat list of strings is one inner list.
    pub fn string_lists(&self) -> Vec<Vec<String>> {
        match self {
            Self::Str(s) => vec![vec![s.clone()]],
            Self::List(items) if items.iter().all(|v| matches!(v, Self::Str(_))) => {
                vec![self.strings()]
            }
            Self::List(items) => items.iter().map(Self::strings).collect(),
        }
    }
}

/// What [`read`] found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Reading {
    /// The value (an empty list when there is none).
    pub value: Value,
    /// The text had no `[`.
    pub no_list: bool,
    /// The list ended before its closing bracket (the value keeps the complete items).
    pub truncated: bool,
}

/// Reads the first list in `text` (see the module docs).
pub fn read(text: &str) -> Reading {
    let chars: Vec<char> = text.chars().collect();
    let Some(start) = chars.iter().position(|&c| c == '[') else {
        return Reading {
            value: Value::List(Vec::new()),
            no_list: true,
            truncated: false,
        };
    };
    let mut p = Parser {
        chars: &chars,
        pos: start,
        truncated: false,
    };
    let value = p.list();
    Reading {
        value,
        no_list: false,
        truncated: p.truncated,
    }
}

struct Parser<'a> {
    chars: &'a [char],
    pos: usize,
    truncated: bool,
}

const OPEN_QUOTES: [char; 5] = ['\'', '"', '‘', '“', '`'];

fn closing(open: char) -> &'static [char] {
    match open {
        '‘' => &['’', '\''],
        '“' => &['”', '"'],
        '\'' => &['\'', '’'],
        '"' => &['"', '”'],
        _ => &['`'],
    }
}

impl Parser<'_> {
    fn peek(&self) -> Option<char> {
        self.chars.get(self.pos).copied()
    }

    fn skip_space(&mut self) {
        while self.peek().is_some_and(char::is_whitespace) {
            self.pos += 1;
        }
    }

    /// At `[`: reads items up to the matching `]`.
    fn list(&mut self) -> Value {
        self.pos += 1; // '['
        let mut items = Vec::new();
        loop {
            self.skip_space();
            match self.peek() {
                None => {
                    self.truncated = true;
                    return Value::List(items);
                }
                Some(']') => {
                    self.pos += 1;
                    return Value::List(items);
                }
                Some(',') => self.pos += 1,
                Some('[') => {
                    let v = self.list();
                    if self.truncated {
                        // Keep an inner list only if it was complete.
                        return Value::List(items);
                    }
                    items.push(v);
                }
                Some(c) if OPEN_QUOTES.contains(&c) => {
                    let Some(s) = self.quoted(c) else {
                        self.truncated = true;
                        return Value::List(items);
                    };
                    items.push(Value::Str(s));
                }
                Some(_) => match self.bare() {
                    Some(s) if !s.is_empty() => items.push(Value::Str(s)),
                    Some(_) => {}
                    None => {
                        self.truncated = true;
                        return Value::List(items);
                    }
                },
            }
        }
    }

    /// A quoted string; `None` when the text ends before the closing quote.
    fn quoted(&mut self, open: char) -> Option<String> {
        let close = closing(open);
        self.pos += 1;
        let mut out = String::new();
        while let Some(c) = self.peek() {
            self.pos += 1;
            if c == '\\' {
                let e = self.peek()?;
                self.pos += 1;
                out.push(match e {
                    'n' => '\n',
                    't' => '\t',
                    other => other,
                });
            } else if close.contains(&c) {
                return Some(out);
            } else {
                out.push(c);
            }
        }
        None
    }

    /// A bare item: up to a `,` or `]` outside parentheses; `None` when the text ends first.
    fn bare(&mut self) -> Option<String> {
        let mut depth = 0usize;
        let mut out = String::new();
        while let Some(c) = self.peek() {
            match c {
                '(' => depth += 1,
                ')' => depth = depth.saturating_sub(1),
                ',' | ']' | '[' if depth == 0 => return Some(out.trim().to_string()),
                _ => {}
            }
            out.push(c);
            self.pos += 1;
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lists(text: &str) -> Vec<Vec<String>> {
        read(text).value.string_lists()
    }

    #[test]
    fn reads_python_lists_of_lists() {
        assert_eq!(
            lists("[['on(red box, rack)', 'under(cyan box, rack)'], [\"inhand(hook)\"]]"),
            vec![
                vec![
                    "on(red box, rack)".to_string(),
                    "under(cyan box, rack)".into()
                ],
                vec!["inhand(hook)".into()],
            ]
        );
        assert_eq!(
            lists("['pick(hook)', 'pull(red box, hook)']"),
            vec![vec!["pick(hook)".to_string(), "pull(red box, hook)".into()]]
        );
    }

    #[test]
    fn tolerates_bare_items_typographic_quotes_and_surrounding_text() {
        let r = read("Sure! [pick(hook), place(hook, rack)] and then");
        assert!(!r.truncated && !r.no_list);
        assert_eq!(r.value.strings(), vec!["pick(hook)", "place(hook, rack)"]);
        assert_eq!(
            read("[‘on(a, b)’, “on(c, d)”]").value.strings(),
            vec!["on(a, b)", "on(c, d)"]
        );
        assert_eq!(read(r"['it\'s']").value.strings(), vec!["it's"]);
    }

    #[test]
    fn keeps_the_complete_items_of_a_cut_list() {
        let r = read("[['on(a, rack)'], ['on(b, rack)', 'on(c");
        assert!(r.truncated);
        assert_eq!(
            r.value.string_lists(),
            vec![vec!["on(a, rack)".to_string()]]
        );
        let r = read("['pick(a)', pla");
        assert!(r.truncated);
        assert_eq!(r.value.strings(), vec!["pick(a)"]);
    }

    #[test]
    fn never_panics_on_garbage() {
        for text in [
            "",
            "]]]",
            "[",
            "[[[[",
            "['",
            "[\\",
            "no list here",
            "[,,,]",
            "[(((",
            "[']'",
        ] {
            let r = read(text);
            let _ = r.value.string_lists();
        }
        assert!(read("no list").no_list);
        assert_eq!(read("[,,]").value, Value::List(vec![]));
    }
}
