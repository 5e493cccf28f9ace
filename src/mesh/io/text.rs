//! Line scanning shared by the text readers: 1-based line numbers, `#` comments stripped,
//! blank lines skipped, `\r\n` accepted, invalid UTF-8 reported with its line.

/// Significant lines of a text file: `(line number, content without comment, trimmed)`.
/// An `Err(line)` is a line that is not valid UTF-8.
pub(crate) struct Lines<'a> {
    rest: &'a [u8],
    line: usize,
}

impl<'a> Lines<'a> {
    pub(crate) fn new(bytes: &'a [u8]) -> Self {
        let bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
        Lines {
            rest: bytes,
            line: 0,
        }
    }
}

impl<'a> Iterator for Lines<'a> {
    type Item = Result<(usize, &'a str), usize>;
    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if self.rest.is_empty() {
                return None;
            }
            let (raw, rest) = match self.rest.iter().position(|&c| c == b'\n') {
                Some(p) => (&self.rest[..p], &self.rest[p + 1..]),
                None => (self.rest, &self.rest[self.rest.len()..]),
            };
            self.rest = rest;
            self.line += 1;
            let s = match std::str::from_utf8(raw) {
                Ok(s) => s,
                Err(_) => return Some(Err(self.line)),
            };
            let s = s.split('#').next().unwrap_or("").trim();
            if !s.is_empty() {
                return Some(Ok((self.line, s)));
            }
        }
    }
}

/// Parse a coordinate; Rust's parser also accepts `nan`, `inf`, `infinity` (any case), which the
/// readers then reject as non-finite with their location.
pub(crate) fn parse_f64(tok: &str) -> Option<f64> {
    tok.parse::<f64>().ok()
}
