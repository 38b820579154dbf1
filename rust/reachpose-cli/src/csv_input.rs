//! The batch input: a CSV file with the header `rx,ry,rz,lx,ly,lz`.
//!
//! The format is plain numbers, so it is read by splitting lines on commas (no quoting):
//! every problem is reported with its physical line number. A hand's three cells all
//! empty leave that hand free in that row; blank lines are skipped.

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
    let mut lines = text.lines().enumerate().map(|(i, line)| (i + 1, line));
    let Some((_, header)) = lines.next() else {
        return Err(CsvError {
            line: 1,
            reason: format!("empty file; expected the header {}", HEADER.join(",")),
        });
    };
    let columns: Vec<&str> = header.split(',').map(str::trim).collect();
    if columns != HEADER {
        return Err(CsvError {
            line: 1,
            reason: format!(
                "header must be {} (found {:?})",
                HEADER.join(","),
                header.trim()
            ),
        });
    }
    let mut rows = Vec::new();
    for (line, content) in lines {
        if content.trim().is_empty() {
            continue;
        }
        rows.push(parse_row(line, content, unit).map_err(|reason| CsvError { line, reason })?);
    }
    Ok(rows)
}

fn parse_row(line: usize, content: &str, unit: Unit) -> Result<BatchRow, String> {
    let cells: Vec<&str> = content.split(',').map(str::trim).collect();
    if cells.len() != HEADER.len() {
        return Err(format!(
            "expected {} fields ({}), found {}",
            HEADER.len(),
            HEADER.join(","),
            cells.len()
        ));
    }
    let mut values = [None; 6];
    for ((value, cell), column) in values.iter_mut().zip(&cells).zip(HEADER) {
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
    }
}
