//! Diagnostics: an error in a file, located, with what to write instead.

use core::fmt;

/// One problem found in a pipeline file (or with what it names).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Diagnostic {
    /// What is wrong.
    pub message: String,
    /// Where: the file as the user named it, 1-based line and column, and the source line.
    pub location: Option<Location>,
    /// What to write or do instead.
    pub help: Option<String>,
}

/// A place in a file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Location {
    /// The file, as the user named it.
    pub file: String,
    /// 1-based line.
    pub line: usize,
    /// 1-based column, in characters.
    pub column: usize,
    /// Number of characters to underline (at least 1).
    pub width: usize,
    /// The text of the line.
    pub source_line: String,
}

impl Location {
    /// Locates byte range `start..end` of `text` (a file named `file`).
    pub fn of(file: &str, text: &str, start: usize, end: usize) -> Location {
        // Byte offsets from a parser may fall inside a multi-byte character: snap them back
        // to the character they are in.
        let floor = |mut i: usize| {
            i = i.min(text.len());
            while !text.is_char_boundary(i) {
                i -= 1;
            }
            i
        };
        let (start, end) = (floor(start), floor(end.max(start + 1)).max(floor(start)));
        let (line, column) = crate::spans::line_col(text, start);
        let source_line = text.lines().nth(line - 1).unwrap_or("").to_string();
        let rest = source_line.chars().count().saturating_sub(column - 1);
        let width = text[start..end]
            .split('\n')
            .next()
            .map_or(1, |s| s.chars().count())
            .clamp(1, rest.max(1));
        Location {
            file: file.to_string(),
            line,
            column,
            width,
            source_line,
        }
    }
}

impl Diagnostic {
    /// A diagnostic without location.
    pub fn new(message: impl Into<String>) -> Self {
        Diagnostic {
            message: message.into(),
            location: None,
            help: None,
        }
    }
    /// Adds a location.
    pub fn at(mut self, location: Location) -> Self {
        self.location = Some(location);
        self
    }
    /// Adds a location if there is one.
    pub fn at_opt(mut self, location: Option<Location>) -> Self {
        self.location = location;
        self
    }
    /// Adds advice.
    pub fn help(mut self, help: impl Into<String>) -> Self {
        self.help = Some(help.into());
        self
    }
}

impl fmt::Display for Diagnostic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "error: {}", self.message)?;
        if let Some(loc) = &self.location {
            let gutter = loc.line.to_string().len();
            let pad = " ".repeat(gutter);
            writeln!(f, "{pad}--> {}:{}:{}", loc.file, loc.line, loc.column)?;
            writeln!(f, "{pad} |")?;
            writeln!(f, "{} | {}", loc.line, loc.source_line.trim_end())?;
            let lead: String = loc
                .source_line
                .chars()
                .take(loc.column - 1)
                .map(|c| if c == '\t' { '\t' } else { ' ' })
                .collect();
            writeln!(f, "{pad} | {lead}{}", "^".repeat(loc.width))?;
        }
        if let Some(help) = &self.help {
            for (i, line) in help.lines().enumerate() {
                if i == 0 {
                    writeln!(f, "  = help: {line}")?;
                } else {
                    writeln!(f, "          {line}")?;
                }
            }
        }
        Ok(())
    }
}

/// Several diagnostics, printed one after the other with a count.
#[derive(Debug, Clone, Default)]
pub struct Diagnostics(pub Vec<Diagnostic>);

impl fmt::Display for Diagnostics {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for d in &self.0 {
            writeln!(f, "{d}")?;
        }
        let n = self.0.len();
        write!(f, "{n} error{} found", if n == 1 { "" } else { "s" })
    }
}

impl std::error::Error for Diagnostics {}
