//! Command-line front end: the clap definitions of every `rrv` command and
//! the glue from validated arguments to the library. No algorithm lives
//! here; each command module loads, calls the library, and reports.

mod compare;
mod compare_methods;
mod compute;
mod divide;
mod engine;
mod export;
mod form_factors;
mod info;
mod interrupt;
mod progress;
mod render;
mod view;

use clap::{Parser, Subcommand};
use rrv::error::{kind_of, Kind};

/// rrv: a diffuse radiosity renderer for RRV XML scenes.
#[derive(Debug, Parser)]
#[command(name = "rrv", version, about, long_about = None, propagate_version = true)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
    /// The format of the scene file: xml, obj, gltf (also .glb) or ply;
    /// without it, from the file's extension (.obj, .gltf, .glb, .ply;
    /// anything else is RRV XML).
    #[arg(long, global = true, value_name = "FORMAT")]
    format: Option<rrv::scene::SceneFormat>,
    /// Also read files a scene names (objectdef file=, mtllib, map_Kd,
    /// glTF buffers and images) from DIR; without it only files under
    /// the scene file's own folder are read. Repeatable.
    #[arg(long = "allow-path", global = true, value_name = "DIR")]
    allow_path: Vec<std::path::PathBuf>,
}

/// The folders `--allow-path` admits, set once by [`run`].
static FILE_ACCESS: std::sync::OnceLock<rrv::scene::FileAccess> = std::sync::OnceLock::new();

/// The files a scene may name beyond its own folder (`--allow-path`).
pub fn file_access() -> rrv::scene::FileAccess {
    FILE_ACCESS.get().cloned().unwrap_or_default()
}

/// The `--format` of this run, set once by [`run`].
static SCENE_FORMAT: std::sync::OnceLock<Option<rrv::scene::SceneFormat>> =
    std::sync::OnceLock::new();

/// The scene format `--format` forces, if any.
pub fn scene_format() -> Option<rrv::scene::SceneFormat> {
    SCENE_FORMAT.get().copied().flatten()
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Describe a scene: entities, triangles, patches, area, emitters,
    /// bounding box, closure, and the memory its form-factor matrix needs.
    Info(info::InfoArgs),
    /// Compute the lit scene: form factors, the radiosity solve to a
    /// tolerance, and the computed file (the main job).
    Compute(compute::ComputeArgs),
    /// Cut a scene into patches and write them in the computed format, in
    /// the order every later command numbers them.
    Divide(divide::DivideArgs),
    /// Compute the form-factor matrix, report its quality and cost, and
    /// optionally write it in Matrix Market format.
    FormFactors(form_factors::FormFactorArgs),
    /// Export a scene or computed file to PLY, OBJ or glTF with radiosity as
    /// vertex colours.
    Export(export::ExportArgs),
    /// Draw a scene or computed file offscreen to a PNG.
    Render(render::RenderArgs),
    /// Look at a scene or computed file in a window (keys: see --help).
    View(view::ViewArgs),
    /// Run several solvers on the same system and compare their residuals
    /// and errors per iteration (or, with --methods, the matrix and
    /// hierarchical methods' time against error): a table, a CSV and a plot.
    Compare(compare::CompareArgs),
}

/// Why a command failed: any error, with its causes. Whether it is the
/// input's fault (exit 2) or the environment's (exit 1) is decided once,
/// by [`exit_status`], from the error's kind; no call site chooses.
pub type Failure = anyhow::Error;

/// A refusal of the command line's own: options that do not go together,
/// an output path that cannot be one. Always the input's fault.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct Refused(pub String);

/// Returns a [`Refused`] error made from a format string.
macro_rules! refuse {
    ($($arg:tt)*) => {
        return Err($crate::cli::Refused(format!($($arg)*)).into())
    };
}
pub(crate) use refuse;

/// The exit status of a failed command, from the kind of its error: 2
/// when the input or the arguments are wrong, 1 when the environment
/// failed (an output that cannot be written, no GPU, out of memory) or
/// the error is of no known kind.
pub fn exit_status(error: &Failure) -> i32 {
    let input = error
        .chain()
        .find_map(|e| {
            if e.downcast_ref::<Refused>().is_some() {
                Some(Kind::Input)
            } else {
                kind_of(e)
            }
        })
        .is_some_and(|kind| kind == Kind::Input);
    if input {
        2
    } else {
        1
    }
}

/// A number from the command line, finite.
pub fn parse_finite(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("'{s}' is not a number"))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("'{s}' is not a finite number"))
    }
}

/// A parsed `--divide` value: a positive, finite area.
pub fn parse_divide(s: &str) -> Result<f64, String> {
    match parse_finite(s)? {
        v if v > 0.0 => Ok(v),
        _ => Err(format!("divide must be a positive finite area, got {s}")),
    }
}

/// How a command cuts the scene into patches, the same for every command
/// that cuts (`compute`, `form-factors`, `compare`, `info`, `divide`), so
/// that the same arguments give the same patches everywhere.
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct CutArgs {
    /// Largest patch area (the 2007 meaning: triangles are split in four
    /// until no piece is larger); without it, --patches chooses.
    #[arg(long, value_parser = parse_divide)]
    divide: Option<f64>,
    /// Without --divide: the finest cut with at most N patches (default
    /// 3000; a scene of N triangles or more: at most N more than its
    /// triangles, the largest cut first), or `triangles` for one patch
    /// per triangle.
    #[arg(long, value_name = "N|triangles", value_parser = parse_patches, conflicts_with = "divide")]
    patches: Option<rrv::pipeline::PatchTarget>,
}

impl CutArgs {
    /// Sets the cut of `options` (`divide` and `patches`) from these
    /// arguments; the default target stays where neither is given.
    pub fn apply(&self, options: &mut rrv::pipeline::Options) {
        options.divide = self.divide;
        if let Some(patches) = self.patches {
            options.patches = patches;
        }
    }

    /// The cut these arguments give `scene` (read from `path`).
    pub fn cut(
        &self,
        scene: &rrv::scene::Scene,
        path: &std::path::Path,
    ) -> Result<rrv::pipeline::Cut, Failure> {
        let mut options = rrv::pipeline::Options::default();
        self.apply(&mut options);
        Ok(rrv::pipeline::Cut::for_scene(scene, &options, path)?)
    }
}

/// A parsed `--patches`: a patch count of at least 1, or `triangles`.
pub fn parse_patches(s: &str) -> Result<rrv::pipeline::PatchTarget, String> {
    if s.trim().eq_ignore_ascii_case("triangles") {
        return Ok(rrv::pipeline::PatchTarget::Triangles);
    }
    match s.trim().parse::<u64>() {
        Ok(n) if n >= 1 => Ok(rrv::pipeline::PatchTarget::Count(n)),
        _ => Err(format!(
            "--patches takes a patch count of at least 1 or `triangles`, got {s}"
        )),
    }
}

/// A parsed `--tolerance`: a relative residual in (0, 1) (at 1 or more
/// the start is already converged).
pub fn parse_tolerance(s: &str) -> Result<f64, String> {
    match parse_finite(s).ok() {
        Some(v) if v > 0.0 && v < 1.0 => Ok(v),
        _ => Err(format!("tolerance must be a number in (0, 1), got {s}")),
    }
}

/// Loads a scene in any format rrv reads (`--format`, else the
/// extension), printing the reader's notices and the degenerate-triangle
/// warning once.
pub fn load(path: &std::path::Path) -> Result<rrv::scene::Scene, Failure> {
    let imported = rrv::scene::load_with(path, scene_format(), &file_access())?;
    for notice in &imported.notices {
        eprintln!("rrv: warning: {notice}");
    }
    warn_degenerate(path, &imported.scene);
    Ok(imported.scene)
}

/// The warnings for the degenerate and duplicate triangles a scene's
/// reader dropped.
pub fn warn_degenerate(path: &std::path::Path, scene: &rrv::scene::Scene) {
    let degenerate = rrv::pipeline::degenerate_warning(path, scene);
    for warning in degenerate
        .into_iter()
        .chain(rrv::pipeline::duplicate_warning(path, scene))
    {
        eprintln!("rrv: {warning}");
    }
}

/// Refuses an output of a command that writes the lit scene as RRV XML
/// (`compute`, `divide`) whose extension names another format that rrv
/// writes or reads (`out.png` got XML with exit 0), saying which command
/// writes that format; then [`check_output_path`]. A name without an
/// extension, or with one rrv does not know (`/dev/stdout`, `run.rrv`),
/// is the user's choice.
pub fn check_xml_output(path: &std::path::Path) -> Result<(), Failure> {
    let extension = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let other = match extension.as_deref() {
        Some("png" | "jpg" | "jpeg") => Some("a picture (rrv render writes PNG)"),
        Some("obj" | "mtl" | "ply" | "gltf" | "glb") => {
            Some("a mesh format (rrv export writes OBJ, PLY and glTF)")
        }
        Some("mtx") => {
            Some("a form-factor matrix (--save-matrix or rrv form-factors -o writes it)")
        }
        _ => None,
    };
    if let Some(what) = other {
        refuse!(
            "output {}: this command writes the scene as RRV XML, and .{} names {what}; \
             give the output a .xml name",
            path.display(),
            extension.unwrap_or_default()
        );
    }
    check_output_path(path)
}

/// Refuses an output path that cannot be written before any work is done:
/// its folder must exist and it must not name a folder itself (exit 2),
/// and a file it would replace must not be read-only (exit 1, as for a
/// write that fails: the file is the environment's).
pub fn check_output_path(path: &std::path::Path) -> Result<(), Failure> {
    if path.is_dir() {
        refuse!("{}: is a folder, not a file", path.display());
    }
    // A link is written at its final target: that file's folder must exist.
    let destination = match rrv::atomic_file::Destination::of(path) {
        Ok(destination) => destination,
        Err(e) => refuse!("{}: {e}", path.display()),
    };
    destination
        .ensure_replaceable()
        .map_err(|e| anyhow::Error::new(e).context(format!("cannot write {}", path.display())))?;
    let file = destination.file;
    let parent = match file.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => std::path::Path::new("."),
    };
    if !parent.is_dir() {
        refuse!(
            "{}: the folder {} does not exist",
            path.display(),
            parent.display()
        );
    }
    Ok(())
}

/// `-q`, `--quiet` of the commands that write one file and say so
/// (`divide`, `export`, `render`), as `compute` and `form-factors` have
/// it: no "wrote" line; warnings and errors are still printed.
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct QuietArgs {
    /// No "wrote ..." line (warnings and errors are still printed).
    #[arg(short, long)]
    pub quiet: bool,
}

impl QuietArgs {
    /// Writes `rrv: {line}` to stderr unless quiet.
    pub fn say(self, line: std::fmt::Arguments) {
        if !self.quiet {
            eprintln!("rrv: {line}");
        }
    }
}

/// `--overwrite-input`, shared by every command that writes files.
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct OverwriteArgs {
    /// Allow an output to be one of the inputs (the same file, through any
    /// path or link). Refused otherwise, so that a failed run never
    /// replaces what it read.
    #[arg(long)]
    pub overwrite_input: bool,
}

/// Refuses, before any work, an output that is one of the inputs (same
/// device and inode) unless `--overwrite-input` allows it. A device or
/// FIFO as the output is written through, not replaced, and is not
/// refused.
pub fn refuse_inputs_as_outputs(
    outputs: &[&std::path::Path],
    inputs: &[&std::path::Path],
    overwrite: OverwriteArgs,
) -> Result<(), Failure> {
    if overwrite.overwrite_input {
        return Ok(());
    }
    for output in outputs {
        let special = rrv::atomic_file::Destination::of(output)
            .map(|d| d.special.is_some())
            .unwrap_or(false);
        if special {
            continue;
        }
        if let Some(input) = inputs
            .iter()
            .find(|input| rrv::atomic_file::same_file(output, input))
        {
            refuse!(
                "{}: the output is the input {} (the same file); name another output, \
                 or give --overwrite-input to replace it",
                output.display(),
                input.display()
            );
        }
    }
    Ok(())
}

/// An output path as a "written" line names it, with what happened when
/// it is a link or a device ("out.xml (a symbolic link: its target ...
/// replaced)").
pub fn written(path: &std::path::Path) -> String {
    let how = rrv::atomic_file::Destination::of(path)
        .map(|d| d.describe())
        .unwrap_or_default();
    format!("{}{how}", path.display())
}

/// Cuts the scene of file `path` at `max_area` (infinity: one patch per
/// triangle), first refusing a cut that needs more patches than ids can
/// number or more memory than the machine has available.
pub fn divide_scene(
    path: &std::path::Path,
    scene: &rrv::scene::Scene,
    max_area: f64,
) -> Result<rrv::mesh::Mesh, Failure> {
    let divide = max_area.is_finite().then_some(max_area);
    Ok(rrv::pipeline::divide_checked(path, scene, divide)?)
}

/// What the summaries of `info`, `form-factors` and `compute` say of the
/// patches hidden inside another body (see `rrv::mesh::exposure`), after
/// the label.
pub fn hidden_summary(mesh: &rrv::mesh::Mesh) -> String {
    let (hidden, partial) = mesh.hidden_and_partial_counts();
    format!(
        "{hidden} patches inside another body or pressed against a surface (no row, \
         B = 0, not drawn, not in the balance), {partial} partly (exposed area, \
         sampled on the exposed part)"
    )
}

/// Writes a command's report to stdout. A closed pipe (`rrv info | head`)
/// is not an error; any other write failure is.
pub fn print_stdout(text: &str) -> Result<(), Failure> {
    use std::io::Write;
    let mut stdout = std::io::stdout().lock();
    match stdout
        .write_all(text.as_bytes())
        .and_then(|()| stdout.flush())
    {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        Err(e) => Err(anyhow::Error::new(e).context("writing to standard output")),
    }
}

/// Parses the arguments, runs the command and returns the exit code.
pub fn run() -> i32 {
    // Temporaries older than this, left by a killed run, are removed.
    rrv::atomic_file::mark_run_start();
    // SIGINT and SIGTERM remove unfinished temporaries and exit 130 / 143.
    interrupt::handle_interrupts();
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            // Help and version are successes; usage errors exit 2.
            let _ = e.print();
            return if e.use_stderr() { 2 } else { 0 };
        }
    };
    let _ = SCENE_FORMAT.set(cli.format);
    let mut access = rrv::scene::FileAccess::new();
    for folder in &cli.allow_path {
        if let Err(e) = access.allow(folder) {
            eprintln!("rrv: error: --allow-path {}: {e}", folder.display());
            return 2;
        }
    }
    let _ = FILE_ACCESS.set(access);
    let result = match cli.command {
        Command::Info(args) => info::run(&args),
        Command::Compute(args) => compute::run(&args),
        Command::Divide(args) => divide::run(&args),
        Command::Compare(args) => compare::run(&args),
        Command::Export(args) => export::run(&args),
        Command::FormFactors(args) => form_factors::run(&args),
        Command::Render(args) => render::run(&args),
        Command::View(args) => view::run(&args),
    };
    match result {
        Ok(()) => 0,
        Err(failure) => {
            eprintln!("rrv: error: {}", rrv::error::chain(failure.as_ref()));
            exit_status(&failure)
        }
    }
}

#[cfg(test)]
mod tests {
    #[derive(Debug, thiserror::Error)]
    enum Outer {
        #[error("{path}: {source}")]
        Says {
            path: String,
            source: std::io::Error,
        },
        #[error("reading {path} failed")]
        Hides {
            path: String,
            source: std::io::Error,
        },
    }

    #[test]
    fn the_exit_status_comes_from_the_kind_alone() {
        use super::{exit_status, Refused};
        use rrv::scene::SceneError;
        let io = || std::io::Error::other("disk full");
        let refused = anyhow::Error::new(Refused("--steps applies to jacobi only".into()));
        assert_eq!(exit_status(&refused), 2);
        let unreadable = anyhow::Error::new(SceneError::Io {
            path: "a.xml".into(),
            source: io(),
        })
        .context("loading");
        assert_eq!(exit_status(&unreadable), 2);
        let unwritable = anyhow::Error::new(SceneError::Write {
            path: "out.xml".into(),
            source: io(),
        })
        .context("writing");
        assert_eq!(exit_status(&unwritable), 1);
        let gpu = anyhow::Error::new(rrv::gpu::GpuError::MapNeverCompleted);
        assert_eq!(exit_status(&gpu), 1);
        let oom = anyhow::Error::new(rrv::memory::OutOfMemory {
            what: "the patches",
            bytes: 1 << 40,
        });
        assert_eq!(exit_status(&oom), 1);
        // An error of no known kind (a bare I/O error) is the environment's.
        assert_eq!(exit_status(&anyhow::Error::new(io())), 1);
    }

    #[test]
    fn every_cause_is_said_once() {
        let io = || std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        let says = anyhow::Error::new(Outer::Says {
            path: "a.xml".into(),
            source: io(),
        });
        assert_eq!(rrv::error::chain(says.as_ref()), "a.xml: no such file");
        let hides = anyhow::Error::new(Outer::Hides {
            path: "a.xml".into(),
            source: io(),
        })
        .context("loading the scene");
        assert_eq!(
            rrv::error::chain(hides.as_ref()),
            "loading the scene: reading a.xml failed: no such file"
        );
    }
}
