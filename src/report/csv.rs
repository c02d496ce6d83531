//! The crate's one way to write and read CSV: [`CsvWriter`] builds a table and saves it
//! atomically, [`CsvTable`] reads one back. RFC 4180 quoting: fields holding a comma, quote or line
//! break are quoted, quotes doubled; line ends `\n`.

use super::ReportError;
use std::fmt::Display;
use std::path::Path;

/// A CSV table built in memory with a fixed header, then saved atomically.
#[derive(Clone, Debug)]
pub struct CsvWriter {
    header: Vec<String>,
    rows: Vec<Vec<String>>,
}

/// One field quoted when it needs to be.
pub fn escape(field: &str) -> String {
    if field.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", field.replace('"', "\"\""))
    } else {
        field.to_string()
    }
}

impl CsvWriter {
    /// A table with these column names.
    pub fn new(header: &[&str]) -> CsvWriter {
        CsvWriter {
            header: header.iter().map(|s| s.to_string()).collect(),
            rows: Vec::new(),
        }
    }

    /// Appends a row; it must have as many fields as the header. Floats print with Rust's shortest
    /// round-trip representation (`{}`), so values read back exactly.
    pub fn row<T: Display>(&mut self, fields: &[T]) -> Result<(), ReportError> {
        if fields.len() != self.header.len() {
            return Err(ReportError::Shape {
                what: format!("CSV row {}", self.rows.len() + 1),
                expected: format!("{} fields ({})", self.header.len(), self.header.join(",")),
                got: fields.len(),
            });
        }
        self.rows
            .push(fields.iter().map(|f| f.to_string()).collect());
        Ok(())
    }

    /// Number of data rows.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// Whether no data rows were added.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// The whole table as text (header first, `\n` line ends).
    pub fn to_csv_string(&self) -> String {
        let mut s = String::new();
        for r in std::iter::once(&self.header).chain(&self.rows) {
            let line: Vec<String> = r.iter().map(|f| escape(f)).collect();
            s.push_str(&line.join(","));
            s.push('\n');
        }
        s
    }

    /// Writes the table atomically.
    pub fn save(&self, path: &Path) -> Result<(), ReportError> {
        crate::util::atomic::write_atomic(path, self.to_csv_string().as_bytes()).map_err(|source| {
            ReportError::Io {
                path: path.to_path_buf(),
                source,
            }
        })
    }
}

/// A CSV table read back (RFC 4180: quoted fields may hold commas, doubled quotes and line
/// breaks; `\n` or `\r\n` line ends; a final line end is optional; blank lines hold no record).
/// The first record is the header; every record must have as many fields as the header.
#[derive(Clone, Debug, PartialEq)]
pub struct CsvTable {
    /// Column names, in file order.
    pub header: Vec<String>,
    /// Data records, each as long as the header.
    pub rows: Vec<Vec<String>>,
}

impl CsvTable {
    /// Parses `text`; `what` names the table in errors (usually its path).
    pub fn parse(text: &str, what: &str) -> Result<CsvTable, ReportError> {
        let bad = |line: usize, msg: &str| ReportError::Csv {
            what: what.to_string(),
            line,
            msg: msg.to_string(),
        };
        let mut records: Vec<(usize, Vec<String>)> = Vec::new();
        let mut record = Vec::new();
        let mut field = String::new();
        let (mut line, mut start_line) = (1usize, 1usize);
        let mut chars = text.chars().peekable();
        let mut quoted = false;
        let mut at_field_start = true;
        while let Some(c) = chars.next() {
            if quoted {
                match c {
                    '"' if chars.peek() == Some(&'"') => {
                        chars.next();
                        field.push('"');
                    }
                    '"' => {
                        quoted = false;
                        if !matches!(chars.peek(), None | Some(',') | Some('\n') | Some('\r')) {
                            return Err(bad(line, "text after a closing quote"));
                        }
                    }
                    '\n' => {
                        line += 1;
                        field.push(c);
                    }
                    _ => field.push(c),
                }
                continue;
            }
            match c {
                '"' if at_field_start => {
                    quoted = true;
                    at_field_start = false;
                }
                '"' => return Err(bad(line, "a quote inside an unquoted field")),
                ',' => {
                    record.push(std::mem::take(&mut field));
                    at_field_start = true;
                }
                '\r' if chars.peek() == Some(&'\n') => {}
                '\n' if record.is_empty() && field.is_empty() && at_field_start => {
                    // a blank line holds no record
                    line += 1;
                    start_line = line;
                }
                '\n' => {
                    record.push(std::mem::take(&mut field));
                    records.push((start_line, std::mem::take(&mut record)));
                    line += 1;
                    start_line = line;
                    at_field_start = true;
                }
                _ => {
                    field.push(c);
                    at_field_start = false;
                }
            }
        }
        if quoted {
            return Err(bad(line, "a quoted field is not closed"));
        }
        if !field.is_empty() || !record.is_empty() {
            record.push(field);
            records.push((start_line, record));
        }
        let mut it = records.into_iter();
        let (_, header) = it.next().ok_or_else(|| bad(1, "no header line"))?;
        let mut rows = Vec::new();
        for (l, r) in it {
            if r.len() != header.len() {
                return Err(bad(
                    l,
                    &format!("{} fields, the header has {}", r.len(), header.len()),
                ));
            }
            rows.push(r);
        }
        Ok(CsvTable { header, rows })
    }

    /// Reads and parses the file at `path`.
    pub fn read(path: &Path) -> Result<CsvTable, ReportError> {
        let text = std::fs::read_to_string(path).map_err(|source| ReportError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        CsvTable::parse(&text, &path.display().to_string())
    }

    /// The index of the column called `name`.
    pub fn column(&self, name: &str) -> Result<usize, ReportError> {
        self.header
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| ReportError::Csv {
                what: format!("column {name}"),
                line: 1,
                msg: format!("not in the header ({})", self.header.join(",")),
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quoting_and_row_length() {
        let mut w = CsvWriter::new(&["name", "value"]);
        w.row(&["a,b", "1.5"]).unwrap();
        w.row(&["say \"hi\"", "2"]).unwrap();
        assert!(w.row(&["only one"]).is_err());
        assert_eq!(
            w.to_csv_string(),
            "name,value\n\"a,b\",1.5\n\"say \"\"hi\"\"\",2\n"
        );
        assert_eq!(w.len(), 2);
    }

    #[test]
    fn reader_undoes_the_writer_and_names_bad_lines() {
        let mut w = CsvWriter::new(&["name", "note"]);
        w.row(&["a,b", "say \"hi\""]).unwrap();
        w.row(&["two\nlines", ""]).unwrap();
        w.row(&["plain", "1.5"]).unwrap();
        let t = CsvTable::parse(&w.to_csv_string(), "t").unwrap();
        assert_eq!(t.header, ["name", "note"]);
        assert_eq!(
            t.rows,
            [
                vec!["a,b".to_string(), "say \"hi\"".into()],
                vec!["two\nlines".into(), "".into()],
                vec!["plain".into(), "1.5".into()],
            ]
        );
        assert_eq!(t.column("note").unwrap(), 1);
        assert!(t.column("missing").is_err());
        // CRLF line ends and no final line end
        let t = CsvTable::parse("a,b\r\n1,2\r\n3,4", "t").unwrap();
        assert_eq!(t.rows, [vec!["1", "2"], vec!["3", "4"]]);
        // a short record names its line (the multi-line field counts its lines)
        let e = CsvTable::parse("a,b\n\"x\ny\",1\n2\n", "t.csv").unwrap_err();
        assert_eq!(e.to_string(), "t.csv:4: 1 fields, the header has 2");
        assert!(CsvTable::parse("a\n\"open\n", "t").is_err());
        assert!(CsvTable::parse("a\nx\"y\n", "t").is_err());
        assert!(CsvTable::parse("a\n\"x\"y\n", "t").is_err());
        assert!(CsvTable::parse("", "t").is_err());
    }
}
