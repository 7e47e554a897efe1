//! CmdStan-layout CSV storage: one file per ensemble.
//!
//! Layout of `{dir}/{prefix}_{chain}.csv` (chain ids are 0-based, equal to the RNG stream):
//!
//! ```text
//! # beadfit ensemble MCMC (affine-invariant; Goodman & Weare 2010, Foreman-Mackey et al. 2013)
//! # version = 0.1.0
//! # model = ptfe_chain
//! # chain_id = 0
//! # seed = 42
//! # ...  (rng, chains, walkers, dim, warmup, steps, thin, stored_steps, draws, moves, ...)
//! # column material__ptfe__youngs_modulus = material.ptfe.youngs_modulus
//! # ...
//! # config = {"chains":4,...}
//! lp__,accept_stat__,material__ptfe__youngs_modulus,...,restitution__pair_1,...
//! -12.5,1,2.31e9,...
//! ```
//!
//! *Column names* follow CmdStan's rules, so that every CmdStan reader (ArviZ's
//! `from_cmdstan`, cmdstanpy, R's posterior) loads the files: a dot separates array indices
//! there (`theta.1.2`), so beadfit's dotted names (`material.ptfe.youngs_modulus`) are
//! written as scalar identifiers, the dots replaced by `__` and any character outside
//! `[A-Za-z0-9_]` by `_` ([`cmdstan_column`]). A `# column IDENT = dotted.name` comment per
//! column records the mapping, and [`read_cmdstan_csv`] maps the names back.
//!
//! *Row order*: one file per independent ensemble (R-hat is computed between ensembles;
//! the walkers of one ensemble are not independent chains), and in the finished file the
//! rows are **walker-major**: all stored steps of walker 0, then of walker 1, ... (row `r`
//! is walker `r / stored_steps`, stored step `r % stored_steps`). A reader that takes a
//! file for one Markov chain then computes autocorrelations along walkers, and its ESS
//! approximates the ensemble ESS beadfit reports (interleaved walkers would look
//! independent and inflate it many times). `accept_stat__` is 1 if the walker's proposal
//! was accepted at that iteration, else 0. Values are written in the shortest form that
//! reads back bit for bit (`nan`, `inf`, `-inf` as CmdStan writes them).
//!
//! While the run is going the file is `{prefix}_{chain}.csv.partial`, its rows appended
//! step by step (step-major: stored step `r / walkers`, walker `r % walkers`);
//! [`Storage::finalize`] reorders it walker-major into the finished file, so an
//! interrupted run never leaves a file that looks complete. On resume the partial file's
//! header is checked against the run and the file is truncated to the checkpointed number
//! of rows, then appended to (a finished file is first reordered back into a partial one).

use std::fs::{self, File, OpenOptions};
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use super::diagnostics::Draws;
use super::storage::{ColumnNames, RunInfo, Storage, StorageError, StoredStep};

/// Writes a float in the shortest representation that parses back to the same bits, in
/// plain notation for moderate magnitudes and scientific otherwise; `nan`, `inf`, `-inf`.
pub fn format_value(v: f64) -> String {
    if v.is_nan() {
        "nan".into()
    } else if v.is_infinite() {
        if v > 0.0 { "inf" } else { "-inf" }.into()
    } else if v == 0.0 || (1e-5..1e16).contains(&v.abs()) {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

/// The CmdStan column name of a beadfit name: the dotted segments joined by `__`, any
/// character outside `[A-Za-z0-9_]` replaced by `_` (CmdStan reads a dot as an array index),
/// except the pointwise log likelihood `log_lik.<r>`, which is such an array.
///
/// ```
/// use beadfit_infer::sample::cmdstan::cmdstan_column;
/// assert_eq!(cmdstan_column("material.ptfe.youngs_modulus"), "material__ptfe__youngs_modulus");
/// assert_eq!(cmdstan_column("predicted.arrival_time_s.3"), "predicted__arrival_time_s__3");
/// assert_eq!(cmdstan_column("material.steel-304.density"), "material__steel_304__density");
/// assert_eq!(cmdstan_column("log_lik.3"), "log_lik.3");
/// ```
pub fn cmdstan_column(name: &str) -> String {
    // A vector's element keeps CmdStan's own form (`log_lik.3`).
    if let Some(index) = name.strip_prefix("log_lik.") {
        if !index.is_empty() && index.bytes().all(|b| b.is_ascii_digit()) {
            return name.to_string();
        }
    }
    name.split('.')
        .map(|seg| {
            seg.chars()
                .map(|c| {
                    if c.is_ascii_alphanumeric() || c == '_' {
                        c
                    } else {
                        '_'
                    }
                })
                .collect::<String>()
        })
        .collect::<Vec<_>>()
        .join("__")
}

/// Row order of the finished file's rows.
const ROW_ORDER_WALKER_MAJOR: &str = "row_order = walker-major: row r is walker r / stored_steps, \
     stored step r % stored_steps (step-major while the file is .csv.partial)";

struct ChainFile {
    writer: BufWriter<File>,
    rows: u64,
}

/// CmdStan-layout CSV back end (see the module docs for the layout).
pub struct CmdStanCsv {
    dir: PathBuf,
    prefix: String,
    model: String,
    names: ColumnNames,
    columns: Vec<String>,
    walkers: usize,
    files: Vec<Option<ChainFile>>,
}

impl std::fmt::Debug for CmdStanCsv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CmdStanCsv")
            .field("dir", &self.dir)
            .field("prefix", &self.prefix)
            .field("model", &self.model)
            .field("names", &self.names)
            .finish_non_exhaustive()
    }
}

fn io_err(action: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> StorageError {
    let path = path.to_path_buf();
    move |source| StorageError::Io {
        action,
        path,
        source,
    }
}

impl CmdStanCsv {
    /// A CSV back end writing `{dir}/{prefix}_{chain}.csv` for model `model` with the given
    /// columns (validated here).
    pub fn new(
        dir: impl Into<PathBuf>,
        prefix: impl Into<String>,
        model: impl Into<String>,
        names: ColumnNames,
    ) -> Result<Self, StorageError> {
        names.validate()?;
        let model = model.into();
        if model.contains(['\n', '\r']) {
            return Err(StorageError::InvalidColumnName { name: model });
        }
        let columns: Vec<String> = names.all().map(|n| cmdstan_column(n)).collect();
        let mut seen = std::collections::HashMap::new();
        for (name, column) in names.all().zip(&columns) {
            if column == "lp__" || column == "accept_stat__" {
                return Err(StorageError::InvalidColumnName { name: name.clone() });
            }
            if let Some(other) = seen.insert(column.as_str(), name) {
                return Err(StorageError::ColumnClash {
                    first: other.clone(),
                    second: name.clone(),
                    column: column.clone(),
                });
            }
        }
        Ok(Self {
            dir: dir.into(),
            prefix: prefix.into(),
            model,
            names,
            columns,
            walkers: 0,
            files: Vec::new(),
        })
    }

    /// Path of the finished file of `chain`.
    pub fn path(&self, chain: usize) -> PathBuf {
        self.dir.join(format!("{}_{chain}.csv", self.prefix))
    }

    /// Path of the file of `chain` while the run is unfinished.
    pub fn partial_path(&self, chain: usize) -> PathBuf {
        self.dir
            .join(format!("{}_{chain}.csv.partial", self.prefix))
    }

    /// The header (comment lines and the column line, each ending in `\n`) of `chain`'s file.
    pub fn header(&self, info: &RunInfo<'_>, chain: usize) -> String {
        let c = info.config;
        let moves: Vec<String> = c.moves.iter().map(|m| m.describe()).collect();
        let config_json =
            serde_json::to_string(c).unwrap_or_else(|e| format!("<unserializable: {e}>"));
        let mut h = String::new();
        let mut line = |s: String| {
            h.push_str(&s);
            h.push('\n');
        };
        line(
            "# beadfit ensemble MCMC (affine-invariant; Goodman & Weare 2010, \
             Foreman-Mackey et al. 2013)"
                .into(),
        );
        line(format!("# version = {}", info.version));
        line(format!("# model = {}", self.model));
        line("# method = sample (ensemble)".into());
        line(format!("# chain_id = {chain}"));
        line(format!("# seed = {}", c.seed));
        line("# rng = ChaCha8Rng::seed_from_u64(seed), stream = chain_id".into());
        line(format!("# chains = {}", c.chains));
        line(format!("# walkers = {}", info.walkers));
        line(format!("# dim = {}", info.dim));
        line(format!("# warmup = {}", c.warmup));
        line(format!("# steps = {}", c.steps));
        line(format!("# thin = {}", c.thin));
        match &c.stop {
            None => {
                line(format!("# stored_steps = {}", c.stored_steps()));
                line(format!(
                    "# draws = {} (stored_steps * walkers)",
                    c.stored_steps() * info.walkers as u64
                ));
            }
            Some(stop) => {
                line(format!(
                    "# stored_steps = at most {} (the run stops once bulk ESS >= {}, \
                     R-hat <= {} and >= {} autocorrelation times, checked every {} stored \
                     steps; the rows below are what was stored)",
                    c.stored_steps(),
                    stop.target_ess,
                    stop.rhat_max,
                    stop.tau_multiple,
                    stop.check_every
                ));
                line(format!(
                    "# draws = at most {} (stored_steps * walkers)",
                    c.stored_steps() * info.walkers as u64
                ));
            }
        }
        line(format!("# moves = {}", moves.join(" + ")));
        line(format!("# {ROW_ORDER_WALKER_MAJOR}"));
        line(
            "# accept_stat__ = 1 if the walker's proposal was accepted at that iteration, else 0"
                .into(),
        );
        line(
            "# values = parameters in user space (as the model maps them), then derived quantities"
                .into(),
        );
        for (name, column) in self.names.all().zip(&self.columns) {
            line(format!("# column {column} = {name}"));
        }
        line(format!("# config = {config_json}"));
        let mut cols = vec!["lp__".to_string(), "accept_stat__".to_string()];
        cols.extend(self.columns.iter().cloned());
        line(cols.join(","));
        h
    }

    fn open_fresh(&self, info: &RunInfo<'_>, chain: usize) -> Result<ChainFile, StorageError> {
        let path = self.partial_path(chain);
        let file = File::create(&path).map_err(io_err("creating", &path))?;
        let mut writer = BufWriter::new(file);
        writer
            .write_all(self.header(info, chain).as_bytes())
            .map_err(io_err("writing", &path))?;
        Ok(ChainFile { writer, rows: 0 })
    }

    /// Re-opens `chain`'s partial file (or the finished one, renamed back), checks the header
    /// and truncates it to `rows` draw rows.
    fn open_resumed(
        &self,
        info: &RunInfo<'_>,
        chain: usize,
        rows: u64,
    ) -> Result<ChainFile, StorageError> {
        let path = self.partial_path(chain);
        if !path.exists() {
            let done = self.path(chain);
            if done.exists() {
                reorder_rows(&done, &path, info.walkers, false)?;
                fs::remove_file(&done).map_err(io_err("removing", &done))?;
            } else {
                return Err(StorageError::MissingFile { chain, path });
            }
        }
        let header = self.header(info, chain);
        let file = File::open(&path).map_err(io_err("opening", &path))?;
        let mut reader = BufReader::new(file);
        let mut offset: u64 = 0;
        let mut buf = Vec::new();
        for (i, expected) in header.lines().enumerate() {
            buf.clear();
            let n = reader
                .read_until(b'\n', &mut buf)
                .map_err(io_err("reading", &path))?;
            let found = String::from_utf8_lossy(&buf);
            if found.trim_end_matches('\n') != expected || !buf.ends_with(b"\n") {
                return Err(StorageError::HeaderMismatch {
                    path,
                    line: i + 1,
                    expected: expected.to_string(),
                    found: found.trim_end_matches('\n').to_string(),
                });
            }
            offset += n as u64;
        }
        let mut found_rows = 0;
        while found_rows < rows {
            buf.clear();
            let n = reader
                .read_until(b'\n', &mut buf)
                .map_err(io_err("reading", &path))?;
            if n == 0 || !buf.ends_with(b"\n") {
                break; // end of file, or a row cut off by a crash
            }
            offset += n as u64;
            found_rows += 1;
        }
        if found_rows < rows {
            return Err(StorageError::PartialTooShort {
                path,
                expected_rows: rows,
                found_rows,
            });
        }
        drop(reader);
        let file = OpenOptions::new()
            .write(true)
            .open(&path)
            .map_err(io_err("opening", &path))?;
        file.set_len(offset).map_err(io_err("truncating", &path))?;
        let mut file = file;
        std::io::Seek::seek(&mut file, std::io::SeekFrom::End(0))
            .map_err(io_err("seeking", &path))?;
        Ok(ChainFile {
            writer: BufWriter::new(file),
            rows,
        })
    }
}

impl Storage for CmdStanCsv {
    fn begin(&mut self, info: &RunInfo<'_>, resume_at: Option<u64>) -> Result<(), StorageError> {
        if self.names.derived.len() != info.blob_len {
            return Err(StorageError::ColumnCount {
                chain: 0,
                expected: self.names.derived.len(),
                found: info.blob_len,
            });
        }
        // Close anything still open from an earlier `run` on the same storage.
        self.flush()?;
        self.files.clear();
        fs::create_dir_all(&self.dir).map_err(io_err("creating directory", &self.dir))?;
        self.walkers = info.walkers;
        for chain in 0..info.config.chains {
            let f = match resume_at {
                None => self.open_fresh(info, chain)?,
                Some(n) => self.open_resumed(info, chain, n * info.walkers as u64)?,
            };
            self.files.push(Some(f));
        }
        Ok(())
    }

    fn record(&mut self, step: &StoredStep<'_>) -> Result<(), StorageError> {
        let walkers = self.walkers;
        let ncol = self.names.len();
        let nparam = self.names.parameters.len();
        let path = self.partial_path(step.chain);
        let file = self
            .files
            .get_mut(step.chain)
            .and_then(Option::as_mut)
            .ok_or(StorageError::NotOpen)?;
        let expected = file.rows / walkers as u64;
        if step.index != expected {
            return Err(StorageError::OutOfOrder {
                chain: step.chain,
                expected,
                found: step.index,
            });
        }
        if step.walkers.len() != walkers {
            return Err(StorageError::WalkerCount {
                chain: step.chain,
                expected: walkers,
                found: step.walkers.len(),
            });
        }
        let mut text = String::new();
        for w in step.walkers {
            let found = w.values.len() + w.blob.len();
            if found != ncol || w.values.len() != nparam {
                return Err(StorageError::ColumnCount {
                    chain: step.chain,
                    expected: ncol,
                    found,
                });
            }
            text.push_str(&format_value(w.log_density));
            text.push_str(if w.accepted { ",1" } else { ",0" });
            for &v in w.values.iter().chain(w.blob) {
                text.push(',');
                text.push_str(&format_value(v));
            }
            text.push('\n');
        }
        file.writer
            .write_all(text.as_bytes())
            .map_err(io_err("writing", &path))?;
        file.rows += walkers as u64;
        Ok(())
    }

    fn flush(&mut self) -> Result<(), StorageError> {
        for (chain, f) in self.files.iter_mut().enumerate() {
            if let Some(f) = f {
                let path = self
                    .dir
                    .join(format!("{}_{chain}.csv.partial", self.prefix));
                f.writer.flush().map_err(io_err("flushing", &path))?;
                f.writer
                    .get_ref()
                    .sync_data()
                    .map_err(io_err("syncing", &path))?;
            }
        }
        Ok(())
    }

    fn finalize(&mut self) -> Result<(), StorageError> {
        self.flush()?;
        for chain in 0..self.files.len() {
            if self.files[chain].take().is_some() {
                let from = self.partial_path(chain);
                let to = self.path(chain);
                reorder_rows(&from, &to, self.walkers, true)?;
                fs::remove_file(&from).map_err(io_err("removing", &from))?;
            }
        }
        self.files.clear();
        Ok(())
    }
}

/// Copies the CSV file `from` to `to` (through a temporary sibling and a rename, so `to`
/// never exists half-written) with its draw rows reordered: step-major (stored step
/// `r / walkers`, walker `r % walkers`) to walker-major when `to_walker_major`, and back
/// otherwise. Comment lines and the column line are kept.
fn reorder_rows(
    from: &Path,
    to: &Path,
    walkers: usize,
    to_walker_major: bool,
) -> Result<(), StorageError> {
    let text = fs::read_to_string(from).map_err(io_err("reading", from))?;
    let mut lines = text.lines();
    let mut out = String::with_capacity(text.len());
    for line in lines.by_ref() {
        out.push_str(line);
        out.push('\n');
        if !line.starts_with('#') {
            break; // the column line
        }
    }
    let rows: Vec<&str> = lines.collect();
    if walkers == 0 || rows.len() % walkers != 0 {
        return Err(read_error(
            from,
            format!("{} rows is not a multiple of {walkers} walkers", rows.len()),
        ));
    }
    let steps = rows.len() / walkers;
    for i in 0..rows.len() {
        let r = if to_walker_major {
            let (walker, step) = (i / steps, i % steps);
            step * walkers + walker
        } else {
            let (step, walker) = (i / walkers, i % walkers);
            walker * steps + step
        };
        out.push_str(rows[r]);
        out.push('\n');
    }
    let tmp = to.with_extension("csv.reordering");
    {
        let mut f = File::create(&tmp).map_err(io_err("creating", &tmp))?;
        f.write_all(out.as_bytes())
            .map_err(io_err("writing", &tmp))?;
        f.sync_data().map_err(io_err("syncing", &tmp))?;
    }
    fs::rename(&tmp, to).map_err(io_err("renaming", &tmp))
}

/// Draws read back from CmdStan-layout CSV files written by [`CmdStanCsv`].
#[derive(Debug, Clone, PartialEq)]
pub struct CmdStanRun {
    /// `lp__`, the parameters and the derived quantities (not `accept_stat__`).
    pub draws: Draws,
    /// Mean `accept_stat__` per chain and walker over the stored steps.
    pub acceptance: Vec<Vec<f64>>,
    /// The comment lines of each file (without `# `).
    pub comments: Vec<Vec<String>>,
}

fn read_error(path: &Path, message: impl Into<String>) -> StorageError {
    StorageError::Read {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// Reads the files of one run (one per chain, in chain order). The number of walkers comes
/// from the `# walkers = N` comment.
pub fn read_cmdstan_csv<P: AsRef<Path>>(paths: &[P]) -> Result<CmdStanRun, StorageError> {
    let mut names: Option<Vec<String>> = None;
    let mut walkers: Option<usize> = None;
    let mut order: Option<bool> = None;
    let mut per_chain: Vec<(Vec<Vec<f64>>, Vec<String>)> = Vec::new();
    for p in paths {
        let path = p.as_ref();
        let text = fs::read_to_string(path).map_err(io_err("reading", path))?;
        let comments: Vec<String> = text
            .lines()
            .take_while(|l| l.starts_with('#'))
            .map(|l| l.trim_start_matches('#').trim().to_string())
            .collect();
        let w = comments
            .iter()
            .find_map(|c| c.strip_prefix("walkers = "))
            .and_then(|v| v.trim().parse::<usize>().ok())
            .ok_or_else(|| read_error(path, "no '# walkers = N' comment"))?;
        if *walkers.get_or_insert(w) != w {
            return Err(read_error(path, "walkers differ between files"));
        }
        let walker_major = comments
            .iter()
            .any(|c| c.starts_with("row_order = walker-major"));
        if *order.get_or_insert(walker_major) != walker_major {
            return Err(read_error(path, "row orders differ between files"));
        }
        let dotted: std::collections::HashMap<&str, &str> = comments
            .iter()
            .filter_map(|c| c.strip_prefix("column "))
            .filter_map(|c| c.split_once(" = "))
            .collect();
        let mut reader = csv::ReaderBuilder::new()
            .comment(Some(b'#'))
            .from_reader(text.as_bytes());
        let header: Vec<String> = reader
            .headers()
            .map_err(|e| read_error(path, e.to_string()))?
            .iter()
            .map(|c| dotted.get(c).copied().unwrap_or(c).to_string())
            .collect();
        if header.len() < 2 || header[0] != "lp__" || header[1] != "accept_stat__" {
            return Err(read_error(
                path,
                "header must start with lp__,accept_stat__",
            ));
        }
        if names.get_or_insert_with(|| header.clone()) != &header {
            return Err(read_error(path, "columns differ between files"));
        }
        let mut rows = Vec::new();
        for (i, record) in reader.records().enumerate() {
            let record = record.map_err(|e| read_error(path, e.to_string()))?;
            let row: Vec<f64> = record
                .iter()
                .map(|v| v.parse::<f64>())
                .collect::<Result<_, _>>()
                .map_err(|e| read_error(path, format!("row {}: {e}", i + 1)))?;
            if row.len() != header.len() {
                return Err(read_error(
                    path,
                    format!("row {} has {} fields", i + 1, row.len()),
                ));
            }
            rows.push(row);
        }
        if rows.is_empty() || rows.len() % w != 0 {
            return Err(read_error(
                path,
                format!(
                    "{} rows is not a positive multiple of {w} walkers",
                    rows.len()
                ),
            ));
        }
        per_chain.push((rows, comments));
    }
    let names = names.ok_or_else(|| read_error(Path::new(""), "no files given"))?;
    let walkers = walkers.unwrap_or(1);
    let steps = per_chain[0].0.len() / walkers;
    if per_chain.iter().any(|(r, _)| r.len() != steps * walkers) {
        return Err(read_error(
            Path::new(""),
            "files have different numbers of rows",
        ));
    }
    let chains = per_chain.len();
    // Row of walker k at stored step s: walker-major in finished files, step-major in files
    // of earlier versions (their header says so).
    let row = |k: usize, s: usize| {
        if order == Some(true) {
            k * steps + s
        } else {
            s * walkers + k
        }
    };
    let mut data = Vec::with_capacity((names.len() - 1) * chains * walkers * steps);
    for col in std::iter::once(0).chain(2..names.len()) {
        for (rows, _) in &per_chain {
            for k in 0..walkers {
                for s in 0..steps {
                    data.push(rows[row(k, s)][col]);
                }
            }
        }
    }
    let acceptance = per_chain
        .iter()
        .map(|(rows, _)| {
            (0..walkers)
                .map(|k| (0..steps).map(|s| rows[row(k, s)][1]).sum::<f64>() / steps as f64)
                .collect()
        })
        .collect();
    let mut draw_names = vec![names[0].clone()];
    draw_names.extend(names[2..].iter().cloned());
    let draws = Draws::new(draw_names, chains, walkers, steps, data)
        .map_err(|e| read_error(Path::new(""), e.to_string()))?;
    Ok(CmdStanRun {
        draws,
        acceptance,
        comments: per_chain.into_iter().map(|(_, c)| c).collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formatted_values_should_read_back_bit_for_bit() {
        for v in [
            0.0,
            -0.0,
            1.0,
            0.1 + 0.2,
            std::f64::consts::PI * 1e9,
            2.1e11,
            1e-7 / 3.0,
            -1e300,
            5e-324,
            f64::MAX,
            123456.789,
        ] {
            let s = format_value(v);
            assert_eq!(s.parse::<f64>().unwrap().to_bits(), v.to_bits(), "{s}");
        }
        assert_eq!(format_value(f64::NAN), "nan");
        assert_eq!(format_value(f64::NEG_INFINITY), "-inf");
        assert!("inf".parse::<f64>().unwrap().is_infinite());
        assert!("nan".parse::<f64>().unwrap().is_nan());
    }
}
