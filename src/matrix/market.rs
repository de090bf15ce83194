//! Matrix Market files of the form-factor matrix (`coordinate real
//! general`, 1-based), so that a repeated or resumed run need not recompute
//! its form factors. Both directions stream: the writer emits the compact
//! CSR row by row, and the reader parses blocks of lines on every core and
//! appends them straight into CSR when the entries come in row order (as
//! rrv writes them), so a matrix is never held twice, nor as a triplet
//! list, and a 48-million-factor file loads in 5 s (nalgebra-sparse's
//! reader took 100 s). Files in any other entry order are sorted after reading.
//! Writing goes through a temporary file renamed into place, so a killed
//! run never leaves half a matrix; reading checks the size against the mesh
//! and refuses, naming the line, anything that is not a form-factor matrix:
//! an entry on the diagonal (a patch sees nothing of itself), an entry
//! listed twice, a factor outside [0, 1], or a row whose factors sum to
//! more than 1 + [`ROW_SUM_TOLERANCE`] (light would be created; the solvers
//! diverge on such a matrix).

use super::{CompactCsr, MatrixError};
use rayon::prelude::*;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::Path;

/// How far above 1 the factors of a loaded row (or one factor) may sum:
/// the tolerance within which rrv closes the rows of closed scenes, whose
/// saved factors carry the engine's rounding but not the closing scale.
pub const ROW_SUM_TOLERANCE: f64 = 1e-2;

/// The header rrv writes and the only kind it reads.
const HEADER: &str = "%%MatrixMarket matrix coordinate real general";

/// Writes `matrix` (its stored f32 factors, in shortest round-trip form;
/// row scales are not saved) to `path` atomically.
pub fn save_matrix_market(path: &Path, matrix: &CompactCsr) -> Result<(), MatrixError> {
    let io_err = |source| MatrixError::Write {
        path: path.to_path_buf(),
        source,
    };
    crate::atomic_file::write_atomically(path, |out| {
        let mut out = BufWriter::with_capacity(1 << 20, out);
        writeln!(out, "{HEADER}")?;
        writeln!(
            out,
            "% form factors F_ij written by rrv: row i receives from column j"
        )?;
        let n = matrix.patch_count();
        writeln!(out, "{n} {n} {}", matrix.nnz())?;
        let mut line = String::with_capacity(64);
        let mut row_number = itoa::Buffer::new();
        let mut column_number = itoa::Buffer::new();
        let mut float = ryu::Buffer::new();
        for i in 0..n {
            let row = matrix.row_view(i);
            let r = row_number.format(i + 1);
            for (&j, &f) in row.senders.iter().zip(row.factors) {
                line.clear();
                line.push_str(r);
                line.push(' ');
                line.push_str(column_number.format(j as u64 + 1));
                line.push(' ');
                // The shortest text that reads back to the same f32.
                line.push_str(float.format_finite(f));
                line.push('\n');
                out.write_all(line.as_bytes())?;
            }
        }
        out.flush()
    })
    .map_err(io_err)
}

/// Reads a form-factor matrix from `path` and checks that it is
/// `expected_patches` square and a form-factor matrix (see the module
/// notes); each refusal names the line.
pub fn load_matrix_market(path: &Path, expected_patches: usize) -> Result<CompactCsr, MatrixError> {
    let file = std::fs::File::open(path).map_err(|source| MatrixError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    // An entry takes at least six bytes ("1 1 0\n"): no more room is
    // reserved than the file can fill, whatever its size line claims.
    let capacity_hint = file.metadata().map_or(0, |m| m.len() as usize / 6);
    let mut reader = MarketReader {
        input: BufReader::with_capacity(1 << 20, file),
        path,
        line: Vec::with_capacity(128),
        line_number: 0,
        block_bytes: BLOCK_BYTES,
    };
    reader.read(expected_patches, capacity_hint)
}

/// The state of one read: the input, its name and the current line.
struct MarketReader<'p, R> {
    input: R,
    path: &'p Path,
    line: Vec<u8>,
    line_number: usize,
    /// Bytes of a block of entry lines ([`BLOCK_BYTES`]; less in tests).
    block_bytes: usize,
}

impl<R: BufRead> MarketReader<'_, R> {
    fn error(&self, message: impl std::fmt::Display) -> MatrixError {
        MatrixError::MatrixMarket {
            path: self.path.to_path_buf(),
            message: match self.line_number {
                0 => message.to_string(),
                line => format!("line {line}: {message}"),
            },
        }
    }

    /// The next line without its end, or `None` at the end of the file.
    fn next_line(&mut self) -> Result<Option<&[u8]>, MatrixError> {
        self.line.clear();
        let read = self
            .input
            .read_until(b'\n', &mut self.line)
            .map_err(|source| MatrixError::Io {
                path: self.path.to_path_buf(),
                source,
            })?;
        if read == 0 {
            return Ok(None);
        }
        self.line_number += 1;
        while matches!(self.line.last(), Some(b'\n' | b'\r')) {
            self.line.pop();
        }
        Ok(Some(&self.line))
    }

    /// Up to [`PARALLEL_BLOCKS`] blocks of whole lines (each ending in a
    /// newline but perhaps the file's last), about `block_bytes` each;
    /// `pending` carries a partial line from one call to the next. No
    /// blocks at the end of the file.
    fn read_blocks(&mut self, pending: &mut Vec<u8>) -> Result<Vec<Vec<u8>>, MatrixError> {
        let mut blocks = Vec::new();
        while blocks.len() < PARALLEL_BLOCKS {
            let mut block = std::mem::take(pending);
            let mut at_end = false;
            // Read until the block is full and holds a line end (a longer
            // line grows it), or the file ends.
            let mut searched = 0;
            loop {
                if block.len() >= self.block_bytes && block[searched..].contains(&b'\n') {
                    break;
                }
                searched = block.len();
                let available = self.input.fill_buf().map_err(|source| MatrixError::Io {
                    path: self.path.to_path_buf(),
                    source,
                })?;
                if available.is_empty() {
                    at_end = true;
                    break;
                }
                let take = available
                    .len()
                    .min(self.block_bytes.saturating_sub(block.len()).max(1));
                block.extend_from_slice(&available[..take]);
                self.input.consume(take);
            }
            if !at_end {
                // Keep the partial last line for the next block.
                let end = block
                    .iter()
                    .rposition(|&c| c == b'\n')
                    .expect("the loop stops at a line end");
                *pending = block.split_off(end + 1);
            }
            if !block.is_empty() {
                blocks.push(block);
            }
            if at_end {
                break;
            }
        }
        Ok(blocks)
    }

    fn read(
        &mut self,
        expected_patches: usize,
        capacity_hint: usize,
    ) -> Result<CompactCsr, MatrixError> {
        let header = match self.next_line()? {
            Some(line) => String::from_utf8_lossy(line).to_lowercase(),
            None => return Err(self.error("the file is empty")),
        };
        let words: Vec<&str> = header.split_whitespace().collect();
        if words.first() != Some(&"%%matrixmarket") {
            return Err(self.error("not a Matrix Market file (no %%MatrixMarket header)"));
        }
        if words[1..] != ["matrix", "coordinate", "real", "general"] {
            return Err(self.error(format!(
                "only 'matrix coordinate real general' is read, the header says '{}'",
                crate::scene::error::cut_to(&words[1..].join(" "), 80)
            )));
        }
        // Comments, then the size line.
        let (rows, cols, entries) = loop {
            let Some(line) = self.next_line()? else {
                return Err(self.error("the file ends before its size line"));
            };
            if line.starts_with(b"%") || line.iter().all(u8::is_ascii_whitespace) {
                continue;
            }
            let mut fields = line
                .split(u8::is_ascii_whitespace)
                .filter(|f| !f.is_empty());
            let mut number = || fields.next().and_then(parse_integer);
            match (number(), number(), number(), fields.next()) {
                (Some(r), Some(c), Some(e), None) => break (r, c, e),
                _ => return Err(self.error("expected the size line 'rows columns entries'")),
            }
        };
        if rows != expected_patches || cols != expected_patches {
            return Err(MatrixError::PatchCountMismatch {
                path: self.path.to_path_buf(),
                expected: expected_patches,
                rows,
                cols,
            });
        }
        let mut assembly = Assembly::new(rows, entries.min(capacity_hint));
        let mut seen = 0usize;
        // The entries, in blocks of whole lines parsed in parallel and
        // appended in file order.
        let mut pending = Vec::new();
        loop {
            let blocks = self.read_blocks(&mut pending)?;
            if blocks.is_empty() {
                break;
            }
            let parsed: Vec<ParsedBlock> = blocks
                .par_iter()
                .map(|block| parse_block(block, rows, cols))
                .collect();
            for (block, result) in blocks.iter().zip(parsed) {
                let block_lines = block.iter().filter(|&&c| c == b'\n').count();
                match result {
                    Ok(list) => {
                        if seen + list.len() > entries {
                            // Name the first line past the announced count.
                            let extra = entries - seen;
                            self.line_number += entry_line(block, extra);
                            return Err(self.error(format!(
                                "more entries than the {entries} the size line announces"
                            )));
                        }
                        seen += list.len();
                        for (i, j, f, line) in list {
                            let line = self.line_number + line as usize;
                            if let Err((line, problem)) =
                                assembly.push(i as usize, j as usize, f, line)
                            {
                                self.line_number = line;
                                return Err(self.error(problem));
                            }
                        }
                    }
                    Err((line, message)) => {
                        self.line_number += line;
                        return Err(self.error(message));
                    }
                }
                self.line_number += block_lines;
            }
        }
        if seen < entries {
            return Err(self.error(format!(
                "the file ends after {seen} of the {entries} entries its size line announces"
            )));
        }
        let (offsets, columns, values) = assembly.finish().map_err(|(line, problem)| {
            self.line_number = line;
            self.error(problem)
        })?;
        CompactCsr::try_from_parts(rows, offsets, columns, values).map_err(|e| {
            MatrixError::MatrixMarket {
                path: self.path.to_path_buf(),
                message: e.to_string(),
            }
        })
    }
}

/// Bytes of one block of entry lines handed to a thread.
const BLOCK_BYTES: usize = 8 << 20;
/// Blocks read before they are parsed, in parallel.
const PARALLEL_BLOCKS: usize = 4;

/// The entries of a block as 0-based (row, column, value, 1-based line
/// within the block), or that line and what is wrong with it.
type ParsedBlock = Result<Vec<(u32, u32, f32, u32)>, (usize, String)>;

/// The entries of a block of whole lines (see [`ParsedBlock`]).
fn parse_block(block: &[u8], rows: usize, cols: usize) -> ParsedBlock {
    let mut list = Vec::with_capacity(block.len() / 16);
    for (k, line) in block.split(|&c| c == b'\n').enumerate() {
        let line = line.strip_suffix(b"\r").unwrap_or(line);
        if line.starts_with(b"%") || line.iter().all(u8::is_ascii_whitespace) {
            continue;
        }
        let Some((i, j, f)) = parse_entry(line) else {
            return Err((k + 1, "expected an entry 'row column value'".to_owned()));
        };
        if i == 0 || j == 0 || i > rows || j > cols {
            return Err((
                k + 1,
                format!(
                    "entry ({i}, {j}) lies outside the {rows} x {cols} matrix (indices are 1-based)"
                ),
            ));
        }
        if !(0.0..=1.0 + ROW_SUM_TOLERANCE as f32).contains(&f) {
            return Err((
                k + 1,
                format!("factor {f} of entry ({i}, {j}) is not in [0, 1]"),
            ));
        }
        if i == j {
            return Err((
                k + 1,
                format!(
                    "entry ({i}, {i}) is on the diagonal: a patch receives nothing from itself"
                ),
            ));
        }
        list.push(((i - 1) as u32, (j - 1) as u32, f, (k + 1) as u32));
    }
    Ok(list)
}

/// The 1-based line within `block` of its entry number `index` (0-based).
fn entry_line(block: &[u8], index: usize) -> usize {
    let mut count = 0;
    for (k, line) in block.split(|&c| c == b'\n').enumerate() {
        let line = line.strip_suffix(b"\r").unwrap_or(line);
        if line.starts_with(b"%") || line.iter().all(u8::is_ascii_whitespace) {
            continue;
        }
        if count == index {
            return k + 1;
        }
        count += 1;
    }
    0
}

/// A non-negative decimal integer.
fn parse_integer(field: &[u8]) -> Option<usize> {
    if field.is_empty() || field.len() > 19 {
        return None;
    }
    field.iter().try_fold(0usize, |n, &d| {
        d.is_ascii_digit().then(|| n * 10 + (d - b'0') as usize)
    })
}

/// `row column value` of one entry line (fields separated by spaces or
/// tabs), scanned by hand: this runs once per factor of the matrix.
fn parse_entry(line: &[u8]) -> Option<(usize, usize, f32)> {
    let mut at = 0;
    let mut field = || {
        while at < line.len() && line[at].is_ascii_whitespace() {
            at += 1;
        }
        let start = at;
        while at < line.len() && !line[at].is_ascii_whitespace() {
            at += 1;
        }
        (at > start).then(|| &line[start..at])
    };
    let i = parse_integer(field()?)?;
    let j = parse_integer(field()?)?;
    let f: f32 = std::str::from_utf8(field()?).ok()?.parse().ok()?;
    field().is_none().then_some((i, j, f))
}

/// Row offsets, column indices and values of an assembled matrix.
type CsrParts = (Vec<usize>, Vec<u32>, Vec<f32>);

/// An entry listed twice, or a row summing above 1: the line (of the
/// file) where it shows, and what is wrong.
type AssemblyProblem = (usize, String);

fn listed_twice(i: usize, j: usize, line: usize) -> AssemblyProblem {
    (
        line,
        format!("entry ({}, {}) is listed a second time", i + 1, j + 1),
    )
}

fn row_sum_above_one(i: usize, sum: f64, line: usize) -> AssemblyProblem {
    (
        line,
        format!(
            "the factors of row {} sum to {sum:.4} here, more than 1 + {ROW_SUM_TOLERANCE} \
             (a patch cannot send more light than leaves it)",
            i + 1
        ),
    )
}

/// Entries turned into CSR as they arrive: appended while they come in row
/// order, collected and sorted once one does not. Duplicates and row sums
/// above 1 are found on the way.
struct Assembly {
    rows: usize,
    /// Row-ordered so far: offsets of the rows started, columns, values.
    offsets: Vec<usize>,
    columns: Vec<u32>,
    values: Vec<f32>,
    /// The sum of the current (last started) row so far.
    row_sum: f64,
    /// Entries out of order (row, column, value, line), once any came; the
    /// entries that came in order before them have line 0 (they precede
    /// every line kept here, so a duplicate of one is named by its own line).
    unordered: Option<Vec<(u32, u32, f32, usize)>>,
}

impl Assembly {
    fn new(rows: usize, expected_entries: usize) -> Assembly {
        let mut offsets = Vec::with_capacity(rows + 1);
        offsets.push(0);
        Assembly {
            rows,
            offsets,
            columns: Vec::with_capacity(expected_entries),
            values: Vec::with_capacity(expected_entries),
            row_sum: 0.0,
            unordered: None,
        }
    }

    /// Adds entry (i, j) = f, read at `line`.
    fn push(&mut self, i: usize, j: usize, f: f32, line: usize) -> Result<(), AssemblyProblem> {
        if let Some(list) = &mut self.unordered {
            list.push((i as u32, j as u32, f, line));
            return Ok(());
        }
        let current = self.offsets.len() - 1;
        let last_column = (self.columns.len() > self.offsets[current])
            .then(|| *self.columns.last().expect("the row has an entry"));
        if i == current && last_column.is_some_and(|c| c as usize == j) {
            return Err(listed_twice(i, j, line));
        } else if i > current || (i == current && last_column.is_none_or(|c| (c as usize) < j)) {
            if i > current {
                self.row_sum = 0.0;
            }
            while self.offsets.len() <= i {
                self.offsets.push(self.columns.len());
            }
            self.columns.push(j as u32);
            self.values.push(f);
            self.row_sum += f64::from(f);
            if self.row_sum > 1.0 + ROW_SUM_TOLERANCE {
                return Err(row_sum_above_one(i, self.row_sum, line));
            }
        } else {
            // Out of order: everything so far becomes triplets.
            let mut list = Vec::with_capacity(self.columns.len() + 1);
            for r in 0..self.offsets.len() {
                let end = self
                    .offsets
                    .get(r + 1)
                    .copied()
                    .unwrap_or(self.columns.len());
                for k in self.offsets[r]..end {
                    list.push((r as u32, self.columns[k], self.values[k], 0));
                }
            }
            list.push((i as u32, j as u32, f, line));
            self.columns = Vec::new();
            self.values = Vec::new();
            self.unordered = Some(list);
        }
        Ok(())
    }

    fn finish(mut self) -> Result<CsrParts, AssemblyProblem> {
        if let Some(mut list) = self.unordered.take() {
            list.sort_unstable_by_key(|&(i, j, _, line)| (i, j, line));
            self.offsets.truncate(1);
            let mut previous: Option<(u32, u32)> = None;
            // The sum of the current row and the last line among its entries.
            let mut row = (0.0f64, 0usize);
            for (k, &(i, j, f, line)) in list.iter().enumerate() {
                if previous == Some((i, j)) {
                    return Err(listed_twice(i as usize, j as usize, line));
                }
                previous = Some((i, j));
                row = (row.0 + f64::from(f), row.1.max(line));
                if list.get(k + 1).is_none_or(|next| next.0 != i) {
                    if row.0 > 1.0 + ROW_SUM_TOLERANCE {
                        return Err(row_sum_above_one(i as usize, row.0, row.1));
                    }
                    row = (0.0, 0);
                }
                while self.offsets.len() <= i as usize {
                    self.offsets.push(self.columns.len());
                }
                self.columns.push(j);
                self.values.push(f);
            }
        }
        while self.offsets.len() <= self.rows {
            self.offsets.push(self.columns.len());
        }
        Ok((self.offsets, self.columns, self.values))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(text: &str, n: usize) -> Result<CompactCsr, MatrixError> {
        read_in_blocks(text, n, BLOCK_BYTES)
    }

    fn read_in_blocks(text: &str, n: usize, block_bytes: usize) -> Result<CompactCsr, MatrixError> {
        let mut reader = MarketReader {
            input: text.as_bytes(),
            path: Path::new("test.mtx"),
            line: Vec::new(),
            line_number: 0,
            block_bytes,
        };
        reader.read(n, text.len())
    }

    #[test]
    fn small_blocks_read_the_same_and_name_the_same_lines() {
        let mut text = String::from("%%MatrixMarket matrix coordinate real general\n4 4 12\n");
        for i in 1..=4 {
            // The three other patches (no diagonal), a comment after the second.
            for (k, j) in (1..=4).filter(|&j| j != i).enumerate() {
                text.push_str(&format!("{i} {j} 0.0{i}{j}\n"));
                if k == 1 {
                    text.push_str("% a comment between entries\n");
                }
            }
        }
        let whole = read(&text, 4).unwrap();
        for block_bytes in [1, 5, 7, 13, 64] {
            assert_eq!(read_in_blocks(&text, 4, block_bytes).unwrap(), whole);
        }
        // Line 10 is the entry (2, 4); break it, and add one entry too many.
        let broken = text.replace("2 4 0.024", "2 4 oops");
        let extra = format!("{text}1 3 0.5\n");
        for block_bytes in [1, 7, 13, BLOCK_BYTES] {
            let err = read_in_blocks(&broken, 4, block_bytes)
                .unwrap_err()
                .to_string();
            assert!(
                err.contains("line 10: expected an entry"),
                "{block_bytes}: {err}"
            );
            let err = read_in_blocks(&extra, 4, block_bytes)
                .unwrap_err()
                .to_string();
            assert!(
                err.contains("line 19: more entries"),
                "{block_bytes}: {err}"
            );
        }
    }

    fn dense(m: &CompactCsr) -> Vec<Vec<f32>> {
        (0..m.patch_count())
            .map(|i| {
                let mut row = vec![0.0; m.patch_count()];
                let v = m.row_view(i);
                for (&j, &f) in v.senders.iter().zip(v.factors) {
                    row[j as usize] = f;
                }
                row
            })
            .collect()
    }

    #[test]
    fn entries_in_any_order_give_the_same_matrix() {
        let ordered = "%%MatrixMarket matrix coordinate real general\n% c\n3 3 4\n1 2 0.5\n1 3 0.25\n3 1 0.75\n3 2 0.125\n";
        let shuffled = "%%MatrixMarket matrix coordinate real general\n3 3 4\n3 2 0.125\n1 3 0.25\n\n3 1 0.75\n1 2 0.5\n";
        let a = read(ordered, 3).unwrap();
        let b = read(shuffled, 3).unwrap();
        assert_eq!(a, b);
        assert_eq!(
            dense(&a),
            vec![
                vec![0.0, 0.5, 0.25],
                vec![0.0, 0.0, 0.0],
                vec![0.75, 0.125, 0.0]
            ]
        );
    }

    #[test]
    fn what_is_not_a_form_factor_matrix_is_refused_at_its_line_in_any_order() {
        let head = "%%MatrixMarket matrix coordinate real general\n3 3 4\n";
        let cases = [
            // Listed twice: in row order, and after the order broke.
            (
                "1 2 0.25\n1 2 0.25\n2 1 0.5\n3 1 0.5\n",
                "line 4: entry (1, 2) is listed a second time",
            ),
            (
                "2 1 0.5\n1 2 0.25\n3 1 0.5\n1 2 0.25\n",
                "line 6: entry (1, 2) is listed a second time",
            ),
            (
                "2 1 0.5\n1 2 0.25\n1 3 0.5\n2 1 0.5\n",
                "line 6: entry (2, 1) is listed a second time",
            ),
            // Rows summing to 3 (every factor tripled), in order and not.
            (
                "1 2 1\n1 3 1\n2 1 1\n3 1 1\n",
                "line 4: the factors of row 1 sum to 2",
            ),
            (
                "2 1 1\n1 2 1\n3 1 1\n1 3 1\n",
                "line 6: the factors of row 1 sum to 2",
            ),
            (
                "1 2 0.5\n1 3 5\n2 1 1\n3 1 1\n",
                "line 4: factor 5 of entry (1, 3) is not in [0, 1]",
            ),
            (
                "1 2 0.5\n2 2 0.5\n2 1 1\n3 1 1\n",
                "line 4: entry (2, 2) is on the diagonal",
            ),
        ];
        for (entries, expected) in cases {
            let text = format!("{head}{entries}");
            for block_bytes in [1, 7, BLOCK_BYTES] {
                let err = read_in_blocks(&text, 3, block_bytes)
                    .unwrap_err()
                    .to_string();
                assert!(
                    err.contains("test.mtx") && err.contains(expected),
                    "{entries:?} in blocks of {block_bytes}: {err}"
                );
            }
        }
        // A huge header is cut in the message.
        let header = format!("%%MatrixMarket {}\n", "x ".repeat(100_000));
        let err = read(&header, 3).unwrap_err().to_string();
        assert!(
            err.len() < 300 && err.contains("bytes in all"),
            "{}",
            err.len()
        );
        // Just within the stated tolerance is accepted.
        let within = format!("{head}1 2 0.5\n1 3 0.505\n2 1 1\n3 1 1\n");
        assert!(read(&within, 3).is_ok());
    }

    #[test]
    fn bad_files_are_refused_with_the_line_and_the_reason() {
        let head = "%%MatrixMarket matrix coordinate real general\n";
        let cases = [
            ("", "the file is empty"),
            ("hello\n", "line 1: not a Matrix Market file"),
            (
                "%%MatrixMarket matrix coordinate real symmetric\n",
                "line 1: only 'matrix coordinate real general'",
            ),
            (
                &format!("{head}% only comments\n"),
                "line 2: the file ends before its size line",
            ),
            (&format!("{head}2 2\n"), "line 2: expected the size line"),
            (
                &format!("{head}2 2 1\n1 x 0.5\n"),
                "line 3: expected an entry",
            ),
            (
                &format!("{head}2 2 1\n1 3 0.5\n"),
                "line 3: entry (1, 3) lies outside",
            ),
            (
                &format!("{head}2 2 1\n0 1 0.5\n"),
                "line 3: entry (0, 1) lies outside",
            ),
            (
                &format!("{head}2 2 1\n1 2 -0.5\n"),
                "line 3: factor -0.5 of entry (1, 2) is not in [0, 1]",
            ),
            (
                &format!("{head}2 2 1\n1 2 NaN\n"),
                "line 3: factor NaN of entry (1, 2) is not in [0, 1]",
            ),
            (
                &format!("{head}2 2 1\n1 2 0.5\n2 1 0.5\n"),
                "line 4: more entries",
            ),
            (
                &format!("{head}2 2 3\n1 2 0.5\n"),
                "line 3: the file ends after 1 of the 3",
            ),
        ];
        for (text, expected) in cases {
            let err = read(text, 2).unwrap_err().to_string();
            assert!(
                err.contains("test.mtx") && err.contains(expected),
                "{text:?}: {err}"
            );
        }
        let err = read(&format!("{head}3 3 0\n"), 2).unwrap_err();
        assert!(matches!(
            err,
            MatrixError::PatchCountMismatch { rows: 3, .. }
        ));
    }

    #[test]
    fn what_is_written_reads_back_bit_for_bit() {
        let m = CompactCsr::try_from_parts(
            3,
            vec![0, 2, 2, 4],
            vec![1, 2, 0, 1],
            vec![0.1, 1.0 / 3.0, f32::MIN_POSITIVE, 0.999_999_94],
        )
        .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.mtx");
        save_matrix_market(&path, &m).unwrap();
        assert_eq!(load_matrix_market(&path, 3).unwrap(), m);
    }
}
