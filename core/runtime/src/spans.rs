//! Where things are in a RON file.
//!
//! serde tells us *what* a file says; this module tells us *where*. It scans RON text into a
//! tree of byte spans (structs, tuples, lists, maps, atoms) so that every later error —
//! an unknown plugin, a port of the wrong type, a stage config its plugin rejects — can point
//! at the exact line and column. It runs only on text that serde already accepted.

/// A value in the source and the byte range it covers.
#[derive(Debug, Clone)]
pub struct Node {
    /// Byte offset of the first character.
    pub start: usize,
    /// Byte offset one past the last character.
    pub end: usize,
    /// What kind of value it is.
    pub kind: Kind,
}

/// The shape of a [`Node`].
#[derive(Debug, Clone)]
pub enum Kind {
    /// A number, identifier, char or other leaf.
    Atom,
    /// A string literal, with its (unescaped, best-effort) contents.
    Str(String),
    /// `Name(key: value, …)` or `(key: value, …)`.
    Struct(Vec<Field>),
    /// `Name(a, b)`, `(a, b)` or `Some(a)`.
    Tuple(Vec<Node>),
    /// `[a, b]`.
    List(Vec<Node>),
    /// `{k: v, …}`.
    Map(Vec<(Node, Node)>),
}

/// One `key: value` of a struct.
#[derive(Debug, Clone)]
pub struct Field {
    /// The key.
    pub key: String,
    /// Byte offset of the key.
    pub key_start: usize,
    /// The value.
    pub value: Node,
}

impl Node {
    /// The value of struct field `key`, looking through `Some(…)`.
    pub fn field(&self, key: &str) -> Option<&Field> {
        match &self.kind {
            Kind::Struct(fields) => fields.iter().find(|f| f.key == key),
            Kind::Tuple(items) if items.len() == 1 => items[0].field(key),
            _ => None,
        }
    }
    /// The items of a list.
    pub fn items(&self) -> &[Node] {
        match &self.kind {
            Kind::List(items) | Kind::Tuple(items) => items,
            _ => &[],
        }
    }
    /// The entries of a map.
    pub fn entries(&self) -> &[(Node, Node)] {
        match &self.kind {
            Kind::Map(entries) => entries,
            _ => &[],
        }
    }
    /// The contents of a string literal.
    pub fn str(&self) -> Option<&str> {
        match &self.kind {
            Kind::Str(s) => Some(s),
            _ => None,
        }
    }
}

/// Scans `text`; `None` if it is not well-formed enough to scan (serde reports why).
pub fn scan(text: &str) -> Option<Node> {
    scan_or_where(text).ok()
}

/// Scans `text`; `Err(offset)`: the byte where the scanner could not go on.
pub fn scan_or_where(text: &str) -> Result<Node, usize> {
    let mut s = Scanner {
        b: text.as_bytes(),
        i: 0,
    };
    s.skip_ws();
    // Optional `#![enable(...)]` attributes at the top.
    while s.peek() == Some(b'#') {
        while let Some(c) = s.peek() {
            s.i += 1;
            if c == b']' {
                break;
            }
        }
        s.skip_ws();
    }
    s.value().ok_or(s.i.min(text.len()))
}

struct Scanner<'a> {
    b: &'a [u8],
    i: usize,
}

impl Scanner<'_> {
    fn peek(&self) -> Option<u8> {
        self.b.get(self.i).copied()
    }

    fn skip_ws(&mut self) {
        loop {
            match self.peek() {
                // RON's whitespace: ASCII's and the vertical tab.
                Some(c) if c.is_ascii_whitespace() || c == 0x0b => self.i += 1,
                Some(b'/') if self.b.get(self.i + 1) == Some(&b'/') => {
                    while let Some(c) = self.peek() {
                        if c == b'\n' {
                            break;
                        }
                        self.i += 1;
                    }
                }
                Some(b'/') if self.b.get(self.i + 1) == Some(&b'*') => {
                    let mut depth = 0usize;
                    while self.i < self.b.len() {
                        if self.b[self.i..].starts_with(b"/*") {
                            depth += 1;
                            self.i += 2;
                        } else if self.b[self.i..].starts_with(b"*/") {
                            depth -= 1;
                            self.i += 2;
                            if depth == 0 {
                                break;
                            }
                        } else {
                            self.i += 1;
                        }
                    }
                }
                _ => return,
            }
        }
    }

    fn value(&mut self) -> Option<Node> {
        self.skip_ws();
        let start = self.i;
        match self.peek()? {
            b'"' => self.string(start),
            b'r' if matches!(self.b.get(self.i + 1), Some(b'"') | Some(b'#')) => {
                self.raw_string(start)
            }
            b'b' if self.b.get(self.i + 1) == Some(&b'"') => {
                self.i += 1;
                self.string(start)
            }
            b'\'' => {
                self.i += 1;
                while let Some(c) = self.peek() {
                    self.i += 1;
                    if c == b'\\' {
                        self.i += 1;
                    } else if c == b'\'' {
                        break;
                    }
                }
                Some(Node {
                    start,
                    end: self.i,
                    kind: Kind::Atom,
                })
            }
            b'[' => {
                self.i += 1;
                let items = self.seq(b']')?;
                Some(Node {
                    start,
                    end: self.i,
                    kind: Kind::List(items),
                })
            }
            b'{' => {
                self.i += 1;
                let mut entries = Vec::new();
                loop {
                    self.skip_ws();
                    if self.peek()? == b'}' {
                        self.i += 1;
                        break;
                    }
                    let k = self.value()?;
                    self.skip_ws();
                    if self.peek()? != b':' {
                        return None;
                    }
                    self.i += 1;
                    let v = self.value()?;
                    entries.push((k, v));
                    self.skip_ws();
                    if self.peek() == Some(b',') {
                        self.i += 1;
                    }
                }
                Some(Node {
                    start,
                    end: self.i,
                    kind: Kind::Map(entries),
                })
            }
            b'(' => self.parens(start),
            c if c.is_ascii_alphabetic() || c == b'_' => {
                while matches!(self.peek(), Some(c) if c.is_ascii_alphanumeric() || c == b'_') {
                    self.i += 1;
                }
                let save = self.i;
                self.skip_ws();
                if self.peek() == Some(b'(') {
                    self.parens(start)
                } else {
                    self.i = save;
                    Some(Node {
                        start,
                        end: self.i,
                        kind: Kind::Atom,
                    })
                }
            }
            _ => {
                // Numbers and anything else: up to the next delimiter.
                while let Some(c) = self.peek() {
                    if c == b',' || c == b')' || c == b']' || c == b'}' || c.is_ascii_whitespace() {
                        break;
                    }
                    self.i += 1;
                }
                (self.i > start).then_some(Node {
                    start,
                    end: self.i,
                    kind: Kind::Atom,
                })
            }
        }
    }

    fn string(&mut self, start: usize) -> Option<Node> {
        self.i += 1; // opening quote
        let mut out = String::new();
        loop {
            let c = self.peek()?;
            self.i += 1;
            match c {
                b'\\' => {
                    let e = self.peek()?;
                    self.i += 1;
                    out.push(match e {
                        b'n' => '\n',
                        b't' => '\t',
                        other => other as char,
                    });
                }
                b'"' => break,
                _ => {
                    // Copy whole UTF-8 sequences.
                    let ch_start = self.i - 1;
                    let mut ch_end = self.i;
                    while ch_end < self.b.len() && (self.b[ch_end] & 0xC0) == 0x80 {
                        ch_end += 1;
                    }
                    out.push_str(core::str::from_utf8(&self.b[ch_start..ch_end]).ok()?);
                    self.i = ch_end;
                }
            }
        }
        Some(Node {
            start,
            end: self.i,
            kind: Kind::Str(out),
        })
    }

    fn raw_string(&mut self, start: usize) -> Option<Node> {
        self.i += 1; // r
        let mut hashes = 0;
        while self.peek() == Some(b'#') {
            hashes += 1;
            self.i += 1;
        }
        if self.peek()? != b'"' {
            return None;
        }
        self.i += 1;
        let from = self.i;
        loop {
            if self.peek()? == b'"'
                && self.b[self.i + 1..]
                    .iter()
                    .take(hashes)
                    .filter(|&&c| c == b'#')
                    .count()
                    == hashes
            {
                let text = core::str::from_utf8(&self.b[from..self.i])
                    .ok()?
                    .to_string();
                self.i += 1 + hashes;
                return Some(Node {
                    start,
                    end: self.i,
                    kind: Kind::Str(text),
                });
            }
            self.i += 1;
        }
    }

    fn seq(&mut self, close: u8) -> Option<Vec<Node>> {
        let mut items = Vec::new();
        loop {
            self.skip_ws();
            if self.peek()? == close {
                self.i += 1;
                return Some(items);
            }
            items.push(self.value()?);
            self.skip_ws();
            if self.peek() == Some(b',') {
                self.i += 1;
            }
        }
    }

    /// `( … )` after an optional name: a struct if the first item is `ident:`, else a tuple.
    fn parens(&mut self, start: usize) -> Option<Node> {
        self.i += 1; // (
        self.skip_ws();
        let save = self.i;
        let is_struct = {
            let mut j = self.i;
            while j < self.b.len() && (self.b[j].is_ascii_alphanumeric() || self.b[j] == b'_') {
                j += 1;
            }
            let ident_len = j - self.i;
            self.i = j;
            self.skip_ws();
            let colon = self.peek() == Some(b':') && self.b.get(self.i + 1) != Some(&b':');
            self.i = save;
            ident_len > 0 && colon
        };
        if !is_struct {
            let items = self.seq(b')')?;
            return Some(Node {
                start,
                end: self.i,
                kind: Kind::Tuple(items),
            });
        }
        let mut fields = Vec::new();
        loop {
            self.skip_ws();
            if self.peek()? == b')' {
                self.i += 1;
                break;
            }
            let key_start = self.i;
            while matches!(self.peek(), Some(c) if c.is_ascii_alphanumeric() || c == b'_') {
                self.i += 1;
            }
            let key = core::str::from_utf8(&self.b[key_start..self.i])
                .ok()?
                .to_string();
            self.skip_ws();
            if self.peek()? != b':' {
                return None;
            }
            self.i += 1;
            let value = self.value()?;
            fields.push(Field {
                key,
                key_start,
                value,
            });
            self.skip_ws();
            if self.peek() == Some(b',') {
                self.i += 1;
            }
        }
        Some(Node {
            start,
            end: self.i,
            kind: Kind::Struct(fields),
        })
    }
}

/// 1-based line and column (in characters) of byte offset `at` in `text`.
pub fn line_col(text: &str, at: usize) -> (usize, usize) {
    let at = at.min(text.len());
    let before = &text[..at];
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    (line, text[line_start..at].chars().count() + 1)
}

/// Byte offset of 1-based `line`, `col` in `text` (clamped to the text).
pub fn offset_of(text: &str, line: usize, col: usize) -> usize {
    let mut offset = 0;
    for (n, l) in text.split_inclusive('\n').enumerate() {
        if n + 1 == line {
            let within: usize = l
                .chars()
                .take(col.saturating_sub(1))
                .map(char::len_utf8)
                .sum();
            return offset + within;
        }
        offset += l.len();
    }
    text.len()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_fields_lists_and_maps() {
        let text = r#"Pipeline( // a comment
            name: "demo",
            stages: [ Stage(name: "a", plugin: "p", config: (gain: 2.0, v: [1, 2]), inputs: {"x": "b.y"}) ],
        )"#;
        let root = scan(text).unwrap();
        assert_eq!(root.field("name").unwrap().value.str(), Some("demo"));
        let stage = &root.field("stages").unwrap().value.items()[0];
        let config = &stage.field("config").unwrap().value;
        assert_eq!(&text[config.start..config.end], "(gain: 2.0, v: [1, 2])");
        let (k, v) = &stage.field("inputs").unwrap().value.entries()[0];
        assert_eq!((k.str(), v.str()), (Some("x"), Some("b.y")));
        assert_eq!(line_col(text, v.start).0, 3);
    }

    #[test]
    fn offsets_and_line_columns_invert() {
        let text = "ab\ncdé\nf";
        for at in [0, 1, 3, 4, 5, 8] {
            let (l, c) = line_col(text, at);
            assert_eq!(offset_of(text, l, c), at);
        }
    }
}
