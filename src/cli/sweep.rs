//! `payload-mpc sweep` and `payload-mpc merge`: fly a sweep (or one shard of it) to NDJSON or CSV records, and put shards back together or summarise them.

use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use clap::{Args, ValueEnum};
use rayon::prelude::*;

use payload_mpc::doc::{self, Merger, Shard, Summarizer, SweepHeader, SweepPlan};
use payload_mpc::service::{self, Keep};

use super::{one_line, read_input, Failure};

/// Arguments of `payload-mpc sweep`.
#[derive(Debug, Args)]
pub struct SweepArgs {
    /// Sweep JSON file (the body of `POST /v1/sweeps`: `missions`, or `base` with `grid`, and
    /// `repeat`), or `-` for standard input.
    #[arg(value_name = "FILE|-")]
    pub file: String,
    /// Fly only shard I of N: the missions whose index is I modulo N (0 <= I < N). Every
    /// shard of a sweep flies the missions the whole sweep would; `payload-mpc merge` puts
    /// their records back together.
    #[arg(long, value_name = "I/N", default_value = "0/1")]
    pub shard: Shard,
    /// Record format.
    #[arg(long, value_enum, default_value_t = RecordFormat::Ndjson)]
    pub format: RecordFormat,
    /// Write to FILE instead of standard output. It appears only when the shard is complete
    /// (written as FILE.partial, then renamed).
    #[arg(long, short, value_name = "FILE")]
    pub output: Option<PathBuf>,
    /// Keep each mission's solve times (wall clock) in its record. Without it a record
    /// depends only on the sweep and the version, so the same sweep gives the same bytes.
    #[arg(long)]
    pub timings: bool,
    /// Worker threads (default: every core).
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,
    /// No progress lines on standard error.
    #[arg(long, short)]
    pub quiet: bool,
}

/// How `sweep` writes its records.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum RecordFormat {
    /// A header line, then one JSON record per mission in index order (what `merge` reads).
    Ndjson,
    /// A header row, then one row per mission: termination, end time, every metric by its
    /// dotted name, and the error of a mission that could not fly.
    Csv,
}

/// Arguments of `payload-mpc merge`.
#[derive(Debug, Args)]
pub struct MergeArgs {
    /// The NDJSON records of every shard of one sweep (`sweep --shard I/N`), in any order; or
    /// one file of a whole sweep, to summarise it or turn it into CSV.
    #[arg(value_name = "FILE", required = true)]
    pub files: Vec<PathBuf>,
    /// What to write: the merged records (`ndjson`, byte for byte what one process flying the
    /// whole sweep writes), the same as CSV, or the sweep's `summary` (JSON: terminations,
    /// and per metric count, mean, min, p05, p50, p95, max).
    #[arg(long, value_enum, default_value_t = MergeFormat::Ndjson)]
    pub format: MergeFormat,
    /// Write to FILE instead of standard output.
    #[arg(long, short, value_name = "FILE")]
    pub output: Option<PathBuf>,
}

/// What `merge` writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum MergeFormat {
    /// The merged records.
    Ndjson,
    /// The merged records as CSV.
    Csv,
    /// The summary of the whole sweep, as JSON.
    Summary,
}

/// Missions flown between two writes: the records go out in index order as each chunk ends.
const CHUNK: usize = 256;

/// The progress line's period.
const PROGRESS_EVERY: Duration = Duration::from_secs(2);

/// Records on standard output or in a file that appears when complete.
struct Sink {
    out: BufWriter<Box<dyn Write>>,
    path: Option<(PathBuf, PathBuf)>,
}

impl Sink {
    fn create(path: Option<&Path>) -> Result<Self, Failure> {
        match path {
            None => Ok(Self { out: BufWriter::new(Box::new(std::io::stdout())), path: None }),
            Some(p) => {
                let mut partial = p.as_os_str().to_owned();
                partial.push(".partial");
                let partial = PathBuf::from(partial);
                let file = File::create(&partial).map_err(|e| Failure::Output(format!("{}: {e}", partial.display())))?;
                Ok(Self { out: BufWriter::new(Box::new(file)), path: Some((partial, p.to_path_buf())) })
            }
        }
    }

    fn line(&mut self, s: &str) -> Result<(), Failure> {
        self.out.write_all(s.as_bytes()).and_then(|_| self.out.write_all(b"\n")).map_err(|e| self.failed(e))
    }

    fn flush(&mut self) -> Result<(), Failure> {
        self.out.flush().map_err(|e| self.failed(e))
    }

    fn failed(&self, e: std::io::Error) -> Failure {
        match &self.path {
            Some((partial, _)) => Failure::Output(format!("{}: {e}", partial.display())),
            None if e.kind() == std::io::ErrorKind::BrokenPipe => Failure::Closed,
            None => Failure::Output(format!("stdout: {e}")),
        }
    }

    fn finish(mut self) -> Result<(), Failure> {
        self.flush()?;
        if let Some((partial, path)) = self.path.take() {
            // Flushed; renaming the open file is safe, and the file is whole from here on.
            std::fs::rename(&partial, &path).map_err(|e| Failure::Output(format!("{}: {e}", path.display())))?;
        }
        Ok(())
    }
}

impl Drop for Sink {
    /// A sink dropped before [`Sink::finish`] (a refusal or a write error part way) removes its
    /// partial file: only complete files are left behind.
    fn drop(&mut self) {
        if let Some((partial, _)) = self.path.take() {
            let _ = std::fs::remove_file(partial);
        }
    }
}

/// `payload-mpc sweep`.
pub fn sweep(args: &SweepArgs) -> Result<(), Failure> {
    let text = read_input(Some(&args.file), "the sweep")?;
    let plan = SweepPlan::parse(&text, usize::MAX).map_err(|e| Failure::Input(one_line(&e.to_string())))?;
    let threads = args.threads.unwrap_or(0);
    if args.threads == Some(0) {
        return Err(Failure::Input("--threads: expected at least 1".into()));
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| Failure::Output(format!("starting {threads} worker threads: {e}")))?;
    let indices: Vec<usize> = args.shard.indices(plan.len()).collect();
    // Every mission of the shard is checked before any flies: a bad grid value fails at once,
    // not an hour in. The first bad one by index is reported.
    let bad = pool.install(|| {
        indices.par_iter().filter_map(|&i| plan.spec(i).err().map(|e| (i, e))).min_by_key(|(i, _)| *i)
    });
    if let Some((i, e)) = bad {
        return Err(Failure::Input(one_line(&format!("{e} (mission {i})"))));
    }
    let mut sink = Sink::create(args.output.as_deref())?;
    let header = SweepHeader::new(&plan, args.shard, args.timings);
    let columns = doc::csv_columns(args.timings);
    match args.format {
        RecordFormat::Ndjson => sink.line(&serde_json::to_string(&header).unwrap_or_default())?,
        RecordFormat::Csv => sink.line(&columns.join(","))?,
    }
    let progress = Progress::new(args.quiet, indices.len(), args.shard);
    let designs = service::sweep_designs();
    for chunk in indices.chunks(CHUNK) {
        // Built again per chunk rather than kept (a shard may hold millions); each was checked
        // above, so this cannot fail unless the plan changed, and then it stops with the field.
        let specs: Vec<_> = chunk.iter().map(|&i| plan.spec(i)).collect::<Result<_, _>>().map_err(|e| {
            Failure::Input(one_line(&e.to_string()))
        })?;
        let base = progress.done();
        let report = |done: usize, _: usize| progress.update(base + done);
        let results = pool.install(|| service::run_sweep_kept(&specs, Some(&report), &designs, Keep::Summary));
        for ((&i, spec), result) in chunk.iter().zip(&specs).zip(&results) {
            let record = doc::sweep_record(i, (spec.controller.kind, spec.controller.estimator), result, args.timings);
            match args.format {
                RecordFormat::Ndjson => sink.line(&record.to_string())?,
                RecordFormat::Csv => sink.line(&doc::csv_row(&record, &columns))?,
            }
        }
        sink.flush()?;
    }
    progress.finish();
    sink.finish()
}

/// Progress on standard error: a line every [`PROGRESS_EVERY`], and one at the end.
struct Progress {
    quiet: bool,
    total: usize,
    shard: Shard,
    started: Instant,
    state: std::sync::Mutex<(usize, Instant)>,
}

impl Progress {
    fn new(quiet: bool, total: usize, shard: Shard) -> Self {
        let now = Instant::now();
        Self { quiet, total, shard, started: now, state: std::sync::Mutex::new((0, now)) }
    }

    fn done(&self) -> usize {
        self.state.lock().map_or(0, |s| s.0)
    }

    fn update(&self, done: usize) {
        let Ok(mut s) = self.state.lock() else { return };
        s.0 = s.0.max(done);
        if !self.quiet && s.1.elapsed() >= PROGRESS_EVERY {
            s.1 = Instant::now();
            let elapsed = self.started.elapsed().as_secs_f64();
            let left = elapsed / s.0.max(1) as f64 * (self.total - s.0) as f64;
            eprintln!(
                "sweep {}: {} of {} missions, {:.0} s, about {:.0} s left",
                self.shard, s.0, self.total, elapsed, left
            );
        }
    }

    fn finish(&self) {
        if !self.quiet {
            eprintln!(
                "sweep {}: {} missions flown in {:.1} s",
                self.shard,
                self.total,
                self.started.elapsed().as_secs_f64()
            );
        }
    }
}

/// One shard's records, read line by line.
struct Source {
    name: String,
    lines: std::io::Lines<BufReader<File>>,
    line: usize,
}

impl Source {
    fn next(&mut self) -> Result<Option<String>, Failure> {
        self.line += 1;
        self.lines.next().transpose().map_err(|e| Failure::Input(format!("{}: line {}: {e}", self.name, self.line)))
    }
}

/// `payload-mpc merge`.
pub fn merge(args: &MergeArgs) -> Result<(), Failure> {
    let mut sources = Vec::with_capacity(args.files.len());
    let mut headers = Vec::with_capacity(args.files.len());
    for path in &args.files {
        let name = path.display().to_string();
        let file = File::open(path).map_err(|e| Failure::Input(format!("{name}: {e}")))?;
        let mut source = Source { name: name.clone(), lines: BufReader::new(file).lines(), line: 0 };
        let first = source.next()?.ok_or_else(|| Failure::Input(format!("{name}: expected a sweep header, got an empty file")))?;
        let header: SweepHeader = serde_json::from_str(&first).map_err(|e| {
            Failure::Input(format!("{name}: line 1: expected the header of `payload-mpc sweep` records: {e}"))
        })?;
        headers.push(header);
        sources.push(source);
    }
    let names: Vec<String> = sources.iter().map(|s| s.name.clone()).collect();
    let (mut merger, order) = Merger::new(&headers, &names).map_err(|e| Failure::Input(e.0))?;
    let mut sink = Sink::create(args.output.as_deref())?;
    let header = merger.header().clone();
    let columns = doc::csv_columns(header.timings);
    match args.format {
        MergeFormat::Ndjson => sink.line(&serde_json::to_string(&header).unwrap_or_default())?,
        MergeFormat::Csv => sink.line(&columns.join(","))?,
        MergeFormat::Summary => {}
    }
    let mut summary = (args.format == MergeFormat::Summary).then(|| Summarizer::new(&header));
    while let Some(shard) = merger.next_source() {
        let source = &mut sources[order[shard]];
        let line = source.next()?.ok_or_else(|| {
            Failure::Input(format!(
                "{}: ends after {} lines; expected the record of mission {} (an unfinished shard?)",
                source.name,
                source.line - 1,
                merger.next_index()
            ))
        })?;
        let record = merger.accept(&line, &source.name).map_err(|e| Failure::Input(format!("{} (line {})", e.0, source.line)))?;
        match (&mut summary, args.format) {
            (Some(s), _) => s.add(&record),
            (None, MergeFormat::Csv) => sink.line(&doc::csv_row(&record, &columns))?,
            // The line as the shard wrote it: merged records are the whole sweep's bytes.
            (None, _) => sink.line(&line)?,
        }
    }
    for source in &mut sources {
        if let Some(extra) = source.next()? {
            if !extra.trim().is_empty() {
                return Err(Failure::Input(format!(
                    "{}: line {}: expected the end of the shard, got more records",
                    source.name, source.line
                )));
            }
        }
    }
    if let Some(s) = summary {
        let text = serde_json::to_string_pretty(&s.finish()).unwrap_or_default();
        sink.line(&text)?;
    }
    sink.finish()
}
