//! The batch input: a CSV file with the header `rx,ry,rz,lx,ly,lz`.
//!
//! Read by the `csv` crate (quoted cells, as spreadsheets and pandas write them, CRLF,
//! a UTF-8 BOM), every cell trimmed; every problem is reported with the line its record
//! starts on. A hand's three cells all empty leave that hand free in that row; blank
//! lines are skipped.

use crate::args::{Unit, parse_finite};

/// The header, column by column.
pub const HEADER: [&str; 6] = ["rx", "ry", "rz", "lx", "ly", "lz"];

/// One data row: the targets of each hand in metres (`None`: that hand is free).
#[derive(Debug, Clone, PartialEq)]
pub struct BatchRow {
    /// 1-based line number in the file.
    pub line: usize,
    pub right: Option<[f64; 3]>,
    pub left: Option<[f64; 3]>,
}

/// What is wrong with the input, and on which line (1-based).
#[derive(Debug, Clone, PartialEq)]
pub struct CsvError {
    pub line: usize,
    pub reason: String,
}

/// Parses and validates the whole file; coordinates are converted from `unit` to metres.
pub fn parse_batch(text: &str, unit: Unit) -> Result<Vec<BatchRow>, CsvError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    // The lines records start on, from their byte offsets: the crate's own line numbers
    // count the line breaks before a record (blank lines, a CRLF's \n) as its start.
    let mut lines = LineCounter::new(text);
    let mut records = reader.records().filter(|record| match record {
        // A line of blanks is one empty cell.
        Ok(record) => !(record.len() == 1 && record[0].is_empty()),
        Err(_) => true,
    });
    let mut line_of = |position: Option<&csv::Position>| {
        position.map_or(1, |p| {
            lines.line_at(usize::try_from(p.byte()).unwrap_or(usize::MAX))
        })
    };
    let failed = |error: csv::Error, line: usize| CsvError {
        line,
        reason: error.to_string(),
    };
    let Some(header) = records.next().transpose().map_err(|e| failed(e, 1))? else {
        return Err(CsvError {
            line: 1,
            reason: format!("empty file; expected the header {}", HEADER.join(",")),
        });
    };
    if header.iter().ne(HEADER) {
        return Err(CsvError {
            line: line_of(header.position()),
            reason: format!(
                "header must be {} (found {:?})",
                HEADER.join(","),
                header.iter().collect::<Vec<_>>().join(",")
            ),
        });
    }
    let mut rows = Vec::new();
    for record in records {
        let record = match record {
            Ok(record) => record,
            Err(error) => {
                let line = line_of(error.position());
                return Err(failed(error, line));
            }
        };
        let line = line_of(record.position());
        rows.push(parse_row(line, &record, unit).map_err(|reason| CsvError { line, reason })?);
    }
    Ok(rows)
}

/// The 1-based line of byte offsets into a text, asked in increasing order.
struct LineCounter<'a> {
    text: &'a [u8],
    offset: usize,
    line: usize,
}

impl<'a> LineCounter<'a> {
    fn new(text: &'a str) -> LineCounter<'a> {
        LineCounter {
            text: text.as_bytes(),
            offset: 0,
            line: 1,
        }
    }

    /// The line of the first byte from `offset` on that is not a line break or a blank.
    fn line_at(&mut self, offset: usize) -> usize {
        let mut offset = offset.clamp(self.offset, self.text.len());
        while offset < self.text.len() && self.text[offset].is_ascii_whitespace() {
            offset += 1;
        }
        // A line ends at \n, \r\n or a lone \r, as the reader takes them.
        let passed = &self.text[self.offset..offset];
        self.line += passed
            .iter()
            .enumerate()
            .filter(|&(k, &b)| b == b'\n' || (b == b'\r' && passed.get(k + 1) != Some(&b'\n')))
            .count();
        self.offset = offset;
        self.line
    }
}

fn parse_row(line: usize, cells: &csv::StringRecord, unit: Unit) -> Result<BatchRow, String> {
    if cells.len() != HEADER.len() {
        // A number holds no comma or line break: a cell that does is the rest of the
        // file after a quote that was never closed.
        let unclosed = if cells.iter().any(|cell| cell.contains([',', '\n', '\r'])) {
            "; a quote (\") opened on this line is not closed"
        } else {
            ""
        };
        return Err(format!(
            "expected {} fields ({}), found {}{unclosed}",
            HEADER.len(),
            HEADER.join(","),
            cells.len()
        ));
    }
    let mut values = [None; 6];
    for ((value, cell), column) in values.iter_mut().zip(cells).zip(HEADER) {
        if !cell.is_empty() {
            *value = Some(parse_finite(cell).map_err(|reason| format!("{column} {reason}"))?);
        }
    }
    let right = hand(&values[0..3], "right", "rx, ry, rz")?;
    let left = hand(&values[3..6], "left", "lx, ly, lz")?;
    if right.is_none() && left.is_none() {
        return Err("both hands are empty: give at least one hand's target".to_string());
    }
    Ok(BatchRow {
        line,
        right: right.map(|p| unit.to_metres(p)),
        left: left.map(|p| unit.to_metres(p)),
    })
}

/// A hand's three cells: all given (a target), all empty (free), or an error.
fn hand(cells: &[Option<f64>], side: &str, columns: &str) -> Result<Option<[f64; 3]>, String> {
    match cells {
        [Some(x), Some(y), Some(z)] => Ok(Some([*x, *y, *z])),
        [None, None, None] => Ok(None),
        _ => Err(format!(
            "{side} hand is partly empty: {columns} must be all given or all empty"
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reason(text: &str) -> (usize, String) {
        let error = parse_batch(text, Unit::M).unwrap_err();
        (error.line, error.reason)
    }

    #[test]
    fn rows_with_free_hands() {
        let text = " rx , ry,rz,lx,ly,lz \r\n-1,2,3,4,5,6\r\n\n-1,2,3,,,\n, , ,4,5,6\n";
        let rows = parse_batch(text, Unit::M).unwrap();
        assert_eq!(rows.len(), 3);
        assert_eq!(rows[0].line, 2);
        assert_eq!(rows[0].right, Some([-1.0, 2.0, 3.0]));
        assert_eq!(rows[0].left, Some([4.0, 5.0, 6.0]));
        assert_eq!((rows[1].line, rows[1].left), (4, None));
        assert_eq!((rows[2].line, rows[2].right), (5, None));
    }

    #[test]
    fn centimetres_become_metres() {
        let rows = parse_batch("rx,ry,rz,lx,ly,lz\n-41.7,-4.3,38.7,,,\n", Unit::Cm).unwrap();
        assert_eq!(
            rows[0].right,
            Some(reachpose::paper::TARGET_SETS[0].right())
        );
    }

    #[test]
    fn problems_name_their_line() {
        assert_eq!(reason("").0, 1);
        assert!(reason("x,y,z\n").1.starts_with("header must be"));
        let (line, why) = reason("rx,ry,rz,lx,ly,lz\n1,2,3,4,5,6\n1,2,3,4,5\n");
        assert_eq!(line, 3);
        assert!(why.contains("found 5"), "{why}");
        let (line, why) = reason("rx,ry,rz,lx,ly,lz\n1,2,3,4,nan,6\n");
        assert_eq!(line, 2);
        assert!(why.starts_with("ly is not a finite number"), "{why}");
        assert!(
            reason("rx,ry,rz,lx,ly,lz\n1,x,3,,,\n")
                .1
                .contains("ry \"x\"")
        );
        assert!(
            reason("rx,ry,rz,lx,ly,lz\n1,,3,,,\n")
                .1
                .contains("right hand")
        );
        assert!(
            reason("rx,ry,rz,lx,ly,lz\n,,,,,\n")
                .1
                .contains("both hands")
        );
        // A quoted cell is one cell: a decimal comma is no number, not a seventh field.
        let (line, why) = reason("rx,ry,rz,lx,ly,lz\n\n\"-0,4\",1,2,,,\n");
        assert_eq!(line, 3);
        assert!(why.contains("rx \"-0,4\""), "{why}");
    }

    #[test]
    fn lines_end_as_the_reader_ends_them() {
        let (line, _) = reason("rx,ry,rz,lx,ly,lz\r1,2,3,,,\r\r1,x,3,,,\r");
        assert_eq!(line, 4);
        let (line, _) = reason("rx,ry,rz,lx,ly,lz\r\n \r\n\r\n1,2,3,,\r\n");
        assert_eq!(line, 4);
    }

    /// What spreadsheets and pandas' QUOTE_ALL write: every cell quoted, the header too.
    #[test]
    fn quoted_cells() {
        let text = "\"rx\",\"ry\",\"rz\",\"lx\",\"ly\",\"lz\"\r\n\"-0.417\",\"-0.043\",\"0.387\",\"\",\"\",\"\"\r\n";
        let rows = parse_batch(text, Unit::M).unwrap();
        assert_eq!(rows.len(), 1);
        assert_eq!(
            (rows[0].line, rows[0].right),
            (2, Some([-0.417, -0.043, 0.387]))
        );
        assert_eq!(rows[0].left, None);
    }
}
