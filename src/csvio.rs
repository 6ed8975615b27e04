//! Small CSV helpers: numeric matrices, and logs with a fixed header, written append-only with their
//! length known (for checkpoints) and read with errors that name the file and line.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use anyhow::{Context, Result, bail};

/// A text file's contents; the error says whether it is missing, unreadable or not UTF-8 text.
pub(crate) fn read_text(path: &Path, what: &str) -> Result<String> {
    crate::files::read_text(path, what, crate::files::Kind::Text)
}

/// The same for a log or a data file (a larger cap).
pub(crate) fn read_log(path: &Path, what: &str) -> Result<String> {
    crate::files::read_text(path, what, crate::files::Kind::Log)
}

/// Read a file of comma-separated numbers, one row per line. A first line with no number in it is
/// taken as a header and skipped; blank lines are skipped. Every value must be finite and every row
/// `width` wide (when given).
pub fn read_matrix(path: &Path, width: Option<usize>, what: &str) -> Result<Vec<Vec<f64>>> {
    let text = read_log(path, &format!("{what} file"))?;
    parse_matrix(&text, width, &format!("{what} file {}", path.display()))
}

pub(crate) fn parse_matrix(text: &str, width: Option<usize>, what: &str) -> Result<Vec<Vec<f64>>> {
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let parsed: Vec<Option<f64>> = fields.iter().map(|f| f.parse::<f64>().ok()).collect();
        if i == 0 && parsed.iter().all(|p| p.is_none()) && fields.iter().all(|f| is_column_name(f)) {
            continue; // header
        }
        let mut row = Vec::with_capacity(fields.len());
        for (j, (f, p)) in fields.iter().zip(&parsed).enumerate() {
            match p {
                Some(v) if v.is_finite() => row.push(*v),
                Some(v) => bail!(
                    "{what}, line {}, column {}: {v} is not a finite number",
                    i + 1,
                    j + 1
                ),
                None => bail!("{what}, line {}, column {}: '{f}' is not a number", i + 1, j + 1),
            }
        }
        if let Some(w) = width
            && row.len() != w
        {
            bail!("{what}, line {}: {} values, expected {w}", i + 1, row.len());
        }
        rows.push(row);
    }
    Ok(rows)
}

/// A header field: a name such as `obs_0`, `reward` or `a 1` (not a number, no punctuation).
fn is_column_name(f: &str) -> bool {
    let mut chars = f.chars();
    chars.next().is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_' || c == ' ' || c == '.')
}

/// A reward stream: one number per line, or the `reward` column of a CSV with a header. Every line
/// has the first line's width; a blank line (but a final newline) is an error.
pub fn read_rewards(path: &Path) -> Result<Vec<f64>> {
    let text = read_log(path, "rewards file")?;
    let what = format!("rewards file {}", path.display());
    let body = text.strip_suffix('\n').unwrap_or(&text);
    let mut lines = body.lines().enumerate().peekable();
    let Some(&(_, first)) = lines.peek() else {
        bail!("{what} is empty");
    };
    let fields: Vec<&str> = first.split(',').map(str::trim).collect();
    let width = fields.len();
    let column = if width == 1 && fields[0].parse::<f64>().is_ok() {
        0
    } else {
        lines.next();
        fields.iter().position(|f| *f == "reward").with_context(|| {
            format!(
                "{what}: no 'reward' column in the header (columns: {})",
                fields.join(", ")
            )
        })?
    };
    let mut out = Vec::new();
    for (i, line) in lines {
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        if line.trim().is_empty() {
            bail!("{what}, line {}: blank line", i + 1);
        }
        if f.len() != width {
            bail!(
                "{what}, line {}: {} fields, the first line has {width}",
                i + 1,
                f.len()
            );
        }
        match f[column].parse::<f64>() {
            Ok(v) if v.is_finite() => out.push(v),
            _ => bail!("{what}, line {}: '{}' is not a finite number", i + 1, f[column]),
        }
    }
    if out.is_empty() {
        bail!("{what}: no rewards after the header");
    }
    Ok(out)
}

/// An append-only CSV log that knows its length in bytes and the CRC-32C of those bytes (a
/// checkpoint records both; a resume checks the file still starts with them and cuts it back to
/// that length, so rows written after the checkpoint are not repeated). Every write error names the
/// file.
pub struct Csv {
    path: std::path::PathBuf,
    w: BufWriter<File>,
    bytes: u64,
    crc: u32,
    /// One encoded row, kept between rows (`put` runs every env step for rewards.csv).
    line: Vec<u8>,
}

/// What a resume found after a log's recorded length: the bytes cut off (rows written after the
/// checkpoint).
pub struct Cut(pub u64);

impl Csv {
    pub fn create(path: &Path, header: &str) -> Result<Csv> {
        let f = crate::files::open_for_writing(
            path,
            std::fs::OpenOptions::new()
                .write(true)
                .create(true)
                .truncate(true),
            "log",
        )?;
        let mut c = Csv {
            path: path.to_path_buf(),
            w: BufWriter::new(f),
            bytes: 0,
            crc: 0,
            line: Vec::new(),
        };
        c.write(format!("{header}\n").as_bytes())?;
        Ok(c)
    }

    /// Reopen a log for appending after cutting it back to `bytes`, once `verify` accepts it.
    pub fn resume(path: &Path, bytes: u64, header: &str, crc: Option<u32>) -> Result<(Csv, Cut)> {
        let (have, prefix) = verify(path, bytes, Some(header), crc)?;
        let f =
            crate::files::open_for_writing(path, std::fs::OpenOptions::new().write(true), "log to resume")?;
        f.set_len(bytes)
            .with_context(|| format!("cutting {} back to {bytes} bytes", path.display()))?;
        let mut w = BufWriter::new(f);
        use std::io::Seek;
        w.seek(std::io::SeekFrom::End(0))?;
        let c = Csv {
            path: path.to_path_buf(),
            w,
            bytes,
            crc: prefix.unwrap_or(0),
            line: Vec::new(),
        };
        Ok((c, Cut(have - bytes)))
    }

    fn write(&mut self, data: &[u8]) -> Result<()> {
        self.w
            .write_all(data)
            .with_context(|| format!("writing {}", self.path.display()))?;
        self.bytes += data.len() as u64;
        self.crc = crate::crc::crc32c_extend(self.crc, data);
        Ok(())
    }

    /// Append one typed row (its fields in the order of the header it was created with).
    pub(crate) fn put<R: serde::Serialize>(&mut self, row: &R) -> Result<()> {
        let mut line = std::mem::take(&mut self.line);
        line.clear();
        let mut w = csv::WriterBuilder::new()
            .has_headers(false)
            .terminator(csv::Terminator::Any(b'\n'))
            .buffer_capacity(256)
            .from_writer(&mut line);
        w.serialize(row)?;
        w.flush()?;
        drop(w);
        let r = self.write(&line);
        self.line = line;
        r
    }

    pub fn flush(&mut self) -> Result<()> {
        self.w
            .flush()
            .with_context(|| format!("writing {}", self.path.display()))
    }
    /// Bytes written so far (header included).
    pub fn bytes(&self) -> u64 {
        self.bytes
    }
    /// The CRC-32C of those bytes.
    pub fn crc(&self) -> u32 {
        self.crc
    }
}

/// The CRC-32C of the first `n` bytes of `data` (None when it is shorter).
/// Whether the log at `path` can be continued at `bytes`, without changing it: its first line is
/// `header` when one is given (a log an older deer wrote with other columns is refused, not
/// extended), it is not shorter than `bytes`, and its first `bytes` have the CRC-32C `crc` the
/// checkpoint recorded (when it recorded one). Returns its length and that prefix's CRC.
pub(crate) fn verify(
    path: &Path,
    bytes: u64,
    header: Option<&str>,
    crc: Option<u32>,
) -> Result<(u64, Option<u32>)> {
    let data = crate::files::read(path, "log to resume", crate::files::Kind::Log)?;
    let first = data.split(|&b| b == b'\n').next().unwrap_or_default();
    if let Some(header) = header.filter(|h| first != h.as_bytes()) {
        bail!(
            "{}: its header is {:?}, but this deer writes {header:?} (a log written by another \
             version of deer cannot be continued)",
            path.display(),
            String::from_utf8_lossy(first)
        );
    }
    let (have, prefix) = (data.len() as u64, crc32c_prefix(&data, bytes));
    check_prefix(path, have, bytes, prefix, crc)?;
    Ok((have, prefix))
}

fn crc32c_prefix(data: &[u8], n: u64) -> Option<u32> {
    (data.len() as u64 >= n).then(|| crate::crc::crc32c(&data[..n as usize]))
}

/// A log about to be resumed at `bytes`: not shorter than that, and its first `bytes` what the
/// checkpoint recorded (when it recorded a CRC).
fn check_prefix(path: &Path, have: u64, bytes: u64, prefix: Option<u32>, want: Option<u32>) -> Result<()> {
    if have < bytes {
        bail!(
            "{} has {have} bytes but the checkpoint recorded {bytes}: the log was cut short",
            path.display()
        );
    }
    if let (Some(got), Some(want)) = (prefix, want)
        && got != want
    {
        bail!(
            "{}: its first {bytes} bytes are not the ones the checkpoint recorded (CRC-32C {got:08x}, \
             recorded {want:08x}): the log or the checkpoint is another run's",
            path.display()
        );
    }
    Ok(())
}

/// A log's row type: one struct per log, whose serde fields give the CSV header (`header`) and,
/// through `TAGS`, the TensorBoard scalars (`scalars`), so a metric has one name, its field's.
pub trait Row: serde::Serialize + serde::de::DeserializeOwned + Default {
    /// (field, TensorBoard tag) of the fields that are also scalars (CleanRL's tags where it has
    /// them); the other fields are CSV only.
    const TAGS: &'static [(&'static str, &'static str)] = &[];
    /// The CSV header: the field names in order (from a serialised default row), computed once.
    fn header() -> &'static str;

    /// The row's scalars for TensorBoard: each tagged field that holds a number (empty fields, as
    /// a loss before learning starts, are left out).
    fn scalars(&self) -> Vec<(&'static str, f64)> {
        let v = serde_json::to_value(self).expect("a row serialises");
        Self::TAGS
            .iter()
            .filter_map(|&(field, tag)| v.get(field).and_then(serde_json::Value::as_f64).map(|x| (tag, x)))
            .collect()
    }
}

/// The header a row type writes: its serde field names in order (from a serialised default row).
pub fn header_of<R: serde::Serialize + Default>() -> String {
    let mut w = csv::WriterBuilder::new().from_writer(Vec::new());
    w.serialize(R::default()).expect("a default row serialises");
    let bytes = w.into_inner().expect("an in-memory writer");
    let text = String::from_utf8(bytes).expect("CSV of UTF-8 names");
    text.lines().next().unwrap_or_default().to_string()
}

/// `impl Row` for row types: `rows!(Type => [("field", "tag"), ...], ...)`.
#[macro_export]
macro_rules! rows {
    ($($t:ty => [$(($f:literal, $tag:literal)),* $(,)?]),* $(,)?) => {$(
        impl $crate::csvio::Row for $t {
            const TAGS: &'static [(&'static str, &'static str)] = &[$(($f, $tag)),*];
            fn header() -> &'static str {
                static H: std::sync::OnceLock<String> = std::sync::OnceLock::new();
                H.get_or_init($crate::csvio::header_of::<$t>)
            }
        }
    )*};
}

/// Read a log of typed rows by its own header's column names: columns the row type does not know
/// are ignored, and an optional field whose column is absent (a log an older deer wrote) reads as
/// absent; a required column that is missing is an error naming it. A file that does not end in a
/// newline was cut off mid-write: an error naming the last line.
pub(crate) fn read_rows<R: Row>(path: &Path) -> Result<Vec<R>> {
    let text = read_log(path, "log")?;
    let header = text.lines().next().unwrap_or("");
    if !text.ends_with('\n') {
        bail!(
            "{}: line {} is incomplete (the file was truncated)",
            path.display(),
            text.lines().count()
        );
    }
    let mut rd = csv::ReaderBuilder::new().from_reader(text.as_bytes());
    rd.deserialize()
        .enumerate()
        .map(|(i, r)| {
            // the line's text only for an error: finding it is a scan from the start
            r.map_err(|e| {
                let line = text.lines().nth(i + 1).unwrap_or("");
                anyhow::anyhow!("{}: line {}: {}", path.display(), i + 2, why(&e, header, line))
            })
        })
        .collect()
}

/// A row's read error in the header's words: the column, its value and what is wrong with it.
fn why(e: &csv::Error, header: &str, line: &str) -> String {
    use csv::DeserializeErrorKind as K;
    match e.kind() {
        csv::ErrorKind::Deserialize { err, .. } => {
            let at = |i: u64| (header.split(',').nth(i as usize), line.split(',').nth(i as usize));
            let (column, value) = err.field().map_or((None, None), at);
            let what = match err.kind() {
                K::ParseFloat(_) => "is not a number".to_string(),
                K::ParseInt(_) => "is not a whole number".to_string(),
                other => format!("is wrong: {other}"),
            };
            format!("{} {:?} {what}", column.unwrap_or("a field"), value.unwrap_or(""))
        }
        csv::ErrorKind::UnequalLengths { len, .. } => {
            format!("{len} fields, expected {}", header.split(',').count())
        }
        _ => e.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_name_the_line() {
        let e = parse_matrix("a,b\n1,2\n3,x\n", Some(2), "actions")
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 3") && e.contains("'x'"), "{e}");
        let e = parse_matrix("1,2\n1,2,3\n", Some(2), "actions")
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 2") && e.contains("expected 2"), "{e}");
        let e = parse_matrix("1,NaN\n", Some(2), "actions")
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 1") && e.contains("not a finite"), "{e}");
        let e = parse_matrix("1,inf\n", Some(2), "actions")
            .unwrap_err()
            .to_string();
        assert!(e.contains("not a finite"), "{e}");
        let e = parse_matrix("f(1),f(2)\n1,2\n", Some(2), "actions")
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 1"), "{e}");
        assert_eq!(
            parse_matrix("x,y\n1,2\n\n3,4\n", Some(2), "a").unwrap(),
            vec![vec![1.0, 2.0], vec![3.0, 4.0]]
        );
    }
}
