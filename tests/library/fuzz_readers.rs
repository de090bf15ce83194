//! A seeded mutation fuzz of every reader of outside input: RRV XML (with
//! an `objectdef file=` target), OBJ with its MTL library, glTF (`.gltf`
//! with a `.bin`, with data URIs, and `.glb`), PLY (ASCII and binary),
//! PNG and JPEG textures (decoded alone and through a material), Matrix
//! Market form-factor files with their patch table, and the computed file
//! `--resume` starts from. Each mutant is written into a scene folder in a
//! temporary directory and read through the library's entry point, inside
//! `catch_unwind` on a thread of its own; it must give either a sane scene
//! (every vertex, colour and area finite, colours in range, counts within
//! the limits) or an error whose message (the whole source chain) is short
//! and names the file. Nothing outside the scene's folder may be read: the
//! folder's parent holds sentinel files the mutants name by `../`.
//!
//! Each reader gets [`DEFAULT_MUTANTS`] mutants (shared among its seed
//! files; a variant of a seed gets a half or a third), the same ones
//! every run; `RRV_FUZZ_MUTANTS=N` asks for N per reader and `RRV_FUZZ_SEED=S` for
//! another series (a failure prints the seed, the case and the mutations,
//! and keeps the mutant under the system's temporary folder).

use base64::Engine as _;
use rrv::export::materials::{gltf_with_materials, obj_with_materials};
use rrv::export::{export, ExportOptions, PlyEncoding};
use rrv::matrix::market::{load_matrix_market, ROW_SUM_TOLERANCE};
use rrv::matrix::{CompactCsr, RowUse};
use rrv::mesh::divide;
use rrv::pipeline::{form_factors, prepare_scene, save_matrix, Options, PatchTarget, Silent};
use rrv::scene::import::texture::mean_colour;
use rrv::scene::shapes::{axis_box, cube_inward};
use rrv::scene::{load_with, FileAccess, Material, Rgb, Scene, SceneBuilder, MAX_TRIANGLES};
use std::error::Error;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// Mutants per reader when `RRV_FUZZ_MUTANTS` is not set.
const DEFAULT_MUTANTS: usize = 300;

/// The longest message an error may have (messages quote only cuts).
const LONGEST_MESSAGE: usize = 2000;

/// A case slower than this counts as a hang (inputs are a few kB).
const CASE_LIMIT: Duration = Duration::from_secs(20);

/// What the sentinel files outside the scene's folder carry: a name in
/// every message that quotes them, and a coordinate and colour no seed has.
const SENTINEL: &str = "SENTINEL";
const SENTINEL_VALUE: f64 = 0.777;

fn mutant_count() -> usize {
    std::env::var("RRV_FUZZ_MUTANTS")
        .ok()
        .map(|v| {
            v.parse()
                .unwrap_or_else(|_| panic!("RRV_FUZZ_MUTANTS={v} is not a count"))
        })
        .unwrap_or(DEFAULT_MUTANTS)
}

fn base_seed() -> u64 {
    std::env::var("RRV_FUZZ_SEED")
        .ok()
        .map(|v| {
            v.parse()
                .unwrap_or_else(|_| panic!("RRV_FUZZ_SEED={v} is not a number"))
        })
        .unwrap_or(0x5eed_2026)
}

/// SplitMix64: the whole random source of the fuzz.
struct SplitMix(u64);

impl SplitMix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (`n` > 0).
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }

    fn pick<'a, T>(&mut self, items: &'a [T]) -> &'a T {
        &items[self.below(items.len())]
    }
}

/// What a mutation puts where a number, a name or a byte was.
const TOKENS: &[&str] = &[
    "",
    "-1",
    "0",
    "1",
    "NaN",
    "nan",
    "inf",
    "-inf",
    "1e308",
    "-1e308",
    "1e309",
    "1e-320",
    "4294967295",
    "4294967296",
    "2147483648",
    "-2147483649",
    "18446744073709551616",
    "99999999999999999999999999",
    "300",
    "-5",
    "0.5,0.5",
    "1,2,3,4",
    " ",
    "\n",
    "\r\n",
    "\t",
    "\"",
    "'",
    "<",
    ">",
    "/>",
    "</scene>",
    "<!--",
    "&amp;",
    "&#0;",
    "{",
    "}",
    "[",
    "]",
    ",",
    ":",
    "null",
    "true",
    "\u{0}",
    "\u{ff}",
    "é",
    "%00",
    "%2e%2e/outside.xml",
    "../outside.xml",
    "../outside.mtl",
    "../outside.png",
    "../outside.bin",
    "/etc/passwd",
    "http://example.com/x",
    "data:,x",
    "data:application/octet-stream;base64,AAAA",
    "f 1 2 3",
    "f -1 -2 -3",
    "v 1e308 -1e308 0",
    "usemtl ",
    "mtllib ",
    "newmtl ",
    "map_Kd ",
    "Kd 2 2 2",
    "Ke -1 0 0",
    "element vertex 4294967295",
    "property list uint uint vertex_indices",
    "end_header",
    "<object name=\"o\"/>",
    "<trianglenext><vertex x=\"1\" y=\"2\" z=\"3\"/></trianglenext>",
    "\"byteOffset\":4294967295",
    "\"count\":4294967295",
    "\"children\":[0]",
    "\"uri\":\"../outside.bin\"",
];

/// What a mutation puts where a number was.
const NUMBERS: &[&str] = &[
    "",
    "-1",
    "0",
    "-0",
    "1",
    "2",
    "0.5",
    "1e-9",
    "NaN",
    "nan",
    "inf",
    "-inf",
    "1e308",
    "-1e308",
    "1e309",
    "1e-320",
    "4294967295",
    "4294967296",
    "2147483648",
    "-2147483649",
    "18446744073709551616",
    "99999999999999999999999999",
    "300",
    "-5",
    "255",
    "256",
    "0x10",
    "1.5e",
    "1,2,3,4",
    "1 2",
];

/// What a mutation puts where a file was named: files outside the scene's
/// folder by every spelling, schemes, the scene itself, nothing.
const PATHS: &[&str] = &[
    "../outside.xml",
    "../outside.mtl",
    "../outside.png",
    "../outside.bin",
    "%2e%2e/outside.xml",
    "..%2Foutside.bin",
    "./../outside.mtl",
    "sub/../../outside.png",
    "/etc/passwd",
    "file:///etc/passwd",
    "http://example.com/x.bin",
    "data:,x",
    "s.xml",
    "part.xml",
    "s.obj",
    "missing.png",
    ".",
    "..",
    "",
];

/// Little-endian words a mutation writes over binary data: zero, one,
/// the extremes, and the bits of NaN and infinity in f32.
const WORDS: [u32; 9] = [
    0,
    1,
    0xffff_ffff,
    0x7fff_ffff,
    0x8000_0000,
    0x7fc0_0000,
    0x7f80_0000,
    0xff80_0000,
    0x0001_0000,
];

/// The byte ranges of `bytes`' lines (without their ends kept apart).
fn lines(bytes: &[u8]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut start = 0;
    for (i, &b) in bytes.iter().enumerate() {
        if b == b'\n' {
            out.push((start, i + 1));
            start = i + 1;
        }
    }
    if start < bytes.len() {
        out.push((start, bytes.len()));
    }
    out
}

/// The maximal runs of bytes for which `class` holds.
fn runs(bytes: &[u8], class: impl Fn(u8) -> bool) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        if class(bytes[i]) {
            let start = i;
            while i < bytes.len() && class(bytes[i]) {
                i += 1;
            }
            out.push((start, i));
        } else {
            i += 1;
        }
    }
    out
}

fn is_number_byte(b: u8) -> bool {
    b.is_ascii_digit() || matches!(b, b'.' | b'-' | b'+' | b'e' | b'E')
}

fn is_word_byte(b: u8) -> bool {
    b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-' | b'/')
}

/// Whether a word names a file a scene refers to.
fn is_file_name(word: &[u8]) -> bool {
    [".xml", ".mtl", ".png", ".jpg", ".bin"]
        .iter()
        .any(|ext| word.ends_with(ext.as_bytes()) && word.len() > ext.len())
}

/// Applies one random mutation to `bytes` and says which.
fn mutate_once(bytes: &mut Vec<u8>, rng: &mut SplitMix) -> String {
    let len = bytes.len();
    let at = if len == 0 { 0 } else { rng.below(len) };
    match rng.below(14) {
        0 if len > 0 => {
            let bit = rng.below(8);
            bytes[at] ^= 1 << bit;
            format!("flip bit {bit} of byte {at}")
        }
        1 if len > 0 => {
            let value = rng.next() as u8;
            bytes[at] = value;
            format!("byte {at} = {value}")
        }
        2 => {
            bytes.truncate(at);
            format!("truncate at {at}")
        }
        3 if len > 0 => {
            let end = (at + 1 + rng.below(16)).min(len);
            bytes.drain(at..end);
            format!("delete {at}..{end}")
        }
        4 => {
            let token = rng.pick(TOKENS);
            bytes.splice(at..at, token.bytes());
            format!("insert {token:?} at {at}")
        }
        5 | 6 => {
            // A value: a number by a number, else a word by any token.
            let (spans, tokens) = if rng.below(3) > 0 {
                (runs(bytes, is_number_byte), NUMBERS)
            } else {
                (runs(bytes, is_word_byte), TOKENS)
            };
            if spans.is_empty() {
                return mutate_once(bytes, rng);
            }
            let (start, end) = *rng.pick(&spans);
            let token = rng.pick(tokens);
            bytes.splice(start..end, token.bytes());
            format!("replace {start}..{end} with {token:?}")
        }
        13 => {
            // A file the input names: another file, or one outside.
            let spans: Vec<_> = runs(bytes, is_word_byte)
                .into_iter()
                .filter(|&(s, e)| is_file_name(&bytes[s..e]))
                .collect();
            if spans.is_empty() {
                return mutate_once(bytes, rng);
            }
            let (start, end) = *rng.pick(&spans);
            let path = rng.pick(PATHS);
            bytes.splice(start..end, path.bytes());
            format!("name {path:?} at {start}..{end}")
        }
        7 => {
            // Duplicate a block of lines, once or many times.
            let lines = lines(bytes);
            if lines.is_empty() {
                return mutate_once(bytes, rng);
            }
            let first = rng.below(lines.len());
            let last = (first + rng.below(4)).min(lines.len() - 1);
            let block = bytes[lines[first].0..lines[last].1].to_vec();
            let times = *rng.pick(&[1, 1, 2, 10, 100]);
            let copies = block.repeat(times);
            let end = lines[last].1;
            bytes.splice(end..end, copies);
            format!("duplicate lines {first}..={last} {times} times")
        }
        8 => {
            let lines = lines(bytes);
            if lines.is_empty() {
                return mutate_once(bytes, rng);
            }
            let first = rng.below(lines.len());
            let last = (first + rng.below(3)).min(lines.len() - 1);
            bytes.drain(lines[first].0..lines[last].1);
            format!("delete lines {first}..={last}")
        }
        9 => {
            let lines = lines(bytes);
            if lines.len() < 2 {
                return mutate_once(bytes, rng);
            }
            let (a, b) = (rng.below(lines.len()), rng.below(lines.len()));
            let (a, b) = (a.min(b), a.max(b));
            let mut out = Vec::with_capacity(len);
            for (i, &(s, e)) in lines.iter().enumerate() {
                let (s, e) = match i {
                    i if i == a => lines[b],
                    i if i == b => lines[a],
                    _ => (s, e),
                };
                out.extend_from_slice(&bytes[s..e]);
            }
            *bytes = out;
            format!("swap lines {a} and {b}")
        }
        10 => {
            let n = *rng.pick(&[300, 5000, 70_000]);
            let fill = *rng.pick(b"x9 %");
            bytes.splice(at..at, std::iter::repeat_n(fill, n));
            format!("insert {n} x {:?} at {at}", fill as char)
        }
        11 if len >= 4 => {
            // A binary field: a word at an aligned offset (most fields are).
            let at = (at & !3).min(len - 4);
            let word = *rng.pick(&WORDS);
            bytes[at..at + 4].copy_from_slice(&word.to_le_bytes());
            format!("word {word:#x} at {at}")
        }
        12 => {
            let to = rng.below(len + 1);
            let (from, to) = (at.min(to), at.max(to));
            let copy = bytes[from..to.min(from + 64)].to_vec();
            let dest = rng.below(len + 1);
            bytes.splice(dest..dest, copy);
            format!("copy {from}..{} to {dest}", to.min(from + 64))
        }
        _ => mutate_once(bytes, rng),
    }
}

/// A mutant of `seed`: one to four mutations (most often one or two).
fn mutant(seed: &[u8], rng: &mut SplitMix) -> (Vec<u8>, Vec<String>) {
    let mut bytes = seed.to_vec();
    let count = *rng.pick(&[1, 1, 1, 2, 2, 3, 4]);
    let ops = (0..count).map(|_| mutate_once(&mut bytes, rng)).collect();
    (bytes, ops)
}

/// The message of an error and every source under it.
fn chain(error: &dyn Error) -> String {
    let mut message = error.to_string();
    let mut source = error.source();
    while let Some(e) = source {
        let text = e.to_string();
        if !message.contains(&text) {
            message.push_str(": ");
            message.push_str(&text);
        }
        source = e.source();
    }
    message
}

/// A scene folder inside a temporary directory whose other entries are
/// the sentinels a scene must not read.
struct Folder {
    _root: tempfile::TempDir,
    dir: PathBuf,
}

impl Folder {
    fn new() -> Folder {
        let root = tempfile::tempdir().unwrap();
        let v = SENTINEL_VALUE;
        let triangle = format!(
            "<triangle><vertex x=\"{v}\" y=\"0\" z=\"0\"/><vertex x=\"0\" y=\"{v}\" z=\"0\"/>\
             <vertex x=\"0\" y=\"0\" z=\"{v}\"/></triangle>"
        );
        let sentinels = [
            (
                "outside.xml",
                format!(
                    "<objectdef name=\"{SENTINEL}\"><triangleset name=\"{SENTINEL}\" \
                     reflectivity=\"{v},{v},{v}\">{triangle}</triangleset></objectdef>"
                ),
            ),
            (
                "outside.mtl",
                format!("newmtl {SENTINEL}\nKd {v} {v} {v}\n"),
            ),
            ("outside.png", SENTINEL.repeat(4)),
        ];
        for (name, text) in sentinels {
            std::fs::write(root.path().join(name), text).unwrap();
        }
        // Triangles, whatever the offset, of corners on the axes at the
        // sentinel value, as f32.
        let corners = [v, 0.0, 0.0, 0.0, v, 0.0, 0.0, 0.0, v].map(|c| c as f32);
        let bin: Vec<u8> = corners
            .iter()
            .cycle()
            .take(9 * 64)
            .flat_map(|c| c.to_le_bytes())
            .collect();
        std::fs::write(root.path().join("outside.bin"), bin).unwrap();
        let dir = root.path().join("scene");
        std::fs::create_dir(&dir).unwrap();
        Folder { _root: root, dir }
    }
}

/// What a case gave when it passed its checks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Outcome {
    /// A sane scene (or matrix, or start values).
    Read,
    /// A short error naming the file (or, for a texture, such a notice).
    Refused,
}

/// Reads a case in its folder and judges it: `Err` says what is wrong.
type Reader<'a> = &'a (dyn Fn(&Path) -> Result<Outcome, String> + Sync);

/// One fuzzed input: the files of a valid case, which of them the mutants
/// change, and how a case is read and judged.
struct Target<'a> {
    name: &'a str,
    /// Every file of the case (name in the scene folder, bytes).
    files: Vec<(String, Vec<u8>)>,
    /// Indices into `files` of the files mutants change.
    mutated: Vec<usize>,
    /// Reads the case in its folder and judges it.
    read: Reader<'a>,
}

/// Writes `files` into `dir`.
fn write_files(dir: &Path, files: &[(String, Vec<u8>)]) {
    for (name, bytes) in files {
        std::fs::write(dir.join(name), bytes).unwrap();
    }
}

/// Runs `read` on another thread under `catch_unwind`; a panic is an
/// `Err`. A case past [`CASE_LIMIT`] (a hang: the thread cannot be
/// stopped) prints `case` and aborts the test process.
fn guarded(read: Reader, dir: &Path, case: &dyn Fn() -> String) -> Result<Outcome, String> {
    std::thread::scope(|scope| {
        let (send, receive) = mpsc::channel();
        scope.spawn(move || {
            let outcome = catch_unwind(AssertUnwindSafe(|| read(dir))).unwrap_or_else(|payload| {
                let text = payload
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_default();
                Err(format!("panicked: {text}"))
            });
            let _ = send.send(outcome);
        });
        match receive.recv_timeout(CASE_LIMIT) {
            Ok(outcome) => outcome,
            Err(_) => {
                eprintln!(
                    "{} ran past {CASE_LIMIT:?}: a hang; aborting the test process",
                    case()
                );
                std::process::abort();
            }
        }
    })
}

/// Reads the valid case (it must pass), then `count` mutants of it.
fn fuzz(target: Target, count: usize) {
    let base = base_seed();
    let seed = base
        ^ target
            .name
            .bytes()
            .fold(0u64, |h, b| h.wrapping_mul(31).wrapping_add(b.into()));
    let mut rng = SplitMix(seed);
    let start = Instant::now();
    let folder = Folder::new();
    write_files(&folder.dir, &target.files);
    let unmutated = guarded(target.read, &folder.dir, &|| {
        format!("{}: the unmutated case", target.name)
    });
    assert!(
        unmutated == Ok(Outcome::Read),
        "{}: the unmutated case gives {unmutated:?}",
        target.name
    );
    let (mut scenes, mut errors) = (0, 0);
    for case in 0..count {
        let mut files = target.files.clone();
        let which = *rng.pick(&target.mutated);
        let (bytes, ops) = mutant(&files[which].1, &mut rng);
        files[which].1 = bytes;
        let folder = Folder::new();
        write_files(&folder.dir, &files);
        // Where a failing mutant is kept, and what it was.
        let keep = || {
            let kept = std::env::temp_dir().join(format!(
                "rrv-fuzz-{}-{seed}-{case}-{}",
                target.name, files[which].0
            ));
            let _ = std::fs::write(&kept, &files[which].1);
            format!(
                "{}: mutant {case} (RRV_FUZZ_SEED={base}) ({}: {}), kept at {}",
                target.name,
                files[which].0,
                ops.join("; "),
                kept.display()
            )
        };
        match guarded(target.read, &folder.dir, &keep) {
            Ok(Outcome::Read) => scenes += 1,
            Ok(Outcome::Refused) => errors += 1,
            Err(e) => panic!("{}: {}", keep(), cut(&e, 3000)),
        }
    }
    eprintln!(
        "fuzz {}: {count} mutants ({scenes} read, {errors} refused) in {:.1?}",
        target.name,
        start.elapsed()
    );
    // The series must reach past the first check of the reader: some
    // mutants read and some are refused (a fuzz whose every mutant is
    // refused at the header tests nothing else).
    if count >= 50 {
        assert!(
            scenes > 0 && errors > 0,
            "{}: {scenes} read, {errors} refused",
            target.name
        );
    }
}

fn cut(text: &str, n: usize) -> &str {
    let mut end = n.min(text.len());
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    &text[..end]
}

/// Judges a refusal: [`Outcome::Refused`] when the message is short,
/// names one of `names` and quotes no sentinel; otherwise what is wrong.
fn judge_error(error: &dyn Error, names: &[&str]) -> Result<Outcome, String> {
    judge_message(&chain(error), names)
}

fn judge_message(message: &str, names: &[&str]) -> Result<Outcome, String> {
    if std::env::var_os("RRV_FUZZ_VERBOSE").is_some() {
        eprintln!("refused: {}", cut(message, 400));
    }
    if message.len() > LONGEST_MESSAGE {
        return Err(format!(
            "a message of {} bytes: {}...",
            message.len(),
            cut(message, 300)
        ));
    }
    if !names.iter().any(|n| message.contains(n)) {
        return Err(format!("the message names none of {names:?}: {message}"));
    }
    if message.contains(SENTINEL) {
        return Err(format!(
            "the message quotes a file outside the scene's folder: {message}"
        ));
    }
    Ok(Outcome::Refused)
}

/// Judges a scene read: finite vertices and areas, colours finite, not
/// negative, reflectivity at most 1, counts within the limits, nothing of
/// the sentinels; notices short.
fn judge_scene(scene: &Scene, notices: &[String]) -> Result<Outcome, String> {
    let count = scene.triangle_count();
    if count == 0 || count > MAX_TRIANGLES {
        return Err(format!("a scene of {count} triangles"));
    }
    if scene.entities.iter().any(|e| e.triangles.is_empty()) {
        return Err("an entity with no triangles".into());
    }
    for (i, t) in scene.triangles().enumerate() {
        if !t.vertices.iter().all(|v| v.is_finite()) {
            return Err(format!("triangle {i} has a vertex {:?}", t.vertices));
        }
        let area = t.area();
        if !area.is_finite() || area <= 0.0 {
            return Err(format!("triangle {i} has area {area}"));
        }
        let m = t.material;
        for (what, colour) in [
            ("emission", m.emission),
            ("reflectivity", m.reflectivity),
            ("radiosity", m.radiosity),
        ] {
            if colour.0.iter().any(|c| !c.is_finite() || *c < 0.0) {
                return Err(format!("triangle {i} has {what} {colour:?}"));
            }
        }
        if m.reflectivity.max_channel() > 1.0 {
            return Err(format!(
                "triangle {i} has reflectivity {:?}",
                m.reflectivity
            ));
        }
        let sentinel = |x: &f64| (x - SENTINEL_VALUE).abs() < 1e-6;
        if m.reflectivity.0.iter().any(sentinel)
            || t.vertices.iter().any(|v| v.to_array().iter().any(sentinel))
        {
            return Err(format!(
                "triangle {i} comes from a file outside the scene's folder"
            ));
        }
    }
    if scene.entities.iter().any(|e| e.name.contains(SENTINEL)) {
        return Err("an entity named from a file outside the scene's folder".into());
    }
    if let Some(c) = scene.camera {
        if !(c.eye.is_finite()
            && c.target.is_finite()
            && c.up.is_finite()
            && c.fov_y_degrees.is_finite())
        {
            return Err(format!("camera {c:?}"));
        }
    }
    for notice in notices {
        if notice.len() > LONGEST_MESSAGE || notice.contains(SENTINEL) {
            return Err(format!(
                "notice of {} bytes: {}",
                notice.len(),
                cut(notice, 300)
            ));
        }
    }
    Ok(Outcome::Read)
}

/// A reader of the scene `file` in the folder through [`load_with`]; the
/// error must name one of `names`.
fn scene_reader(
    file: &'static str,
    names: &'static [&'static str],
) -> impl Fn(&Path) -> Result<Outcome, String> + Sync {
    move |dir: &Path| match load_with(&dir.join(file), None, &FileAccess::default()) {
        Ok(imported) => judge_scene(&imported.scene, &imported.notices),
        Err(e) => judge_error(&e, names),
    }
}

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(path)
}

fn repo_file(path: &str) -> Vec<u8> {
    std::fs::read(repo(path)).unwrap()
}

fn file(name: &str, bytes: impl Into<Vec<u8>>) -> (String, Vec<u8>) {
    (name.to_owned(), bytes.into())
}

/// A closed room with a lamp and a block: two entities, two materials.
fn room() -> Scene {
    let wall = Material {
        reflectivity: Rgb::new(0.75, 0.5, 0.25),
        ..Material::default()
    };
    let lamp = Material {
        emission: Rgb::new(8.0, 6.0, 4.0),
        reflectivity: Rgb::splat(0.5),
        ..Material::default()
    };
    let mut room = axis_box(
        "room",
        glam::DVec3::ZERO,
        glam::DVec3::new(4.0, 3.0, 4.0),
        true,
        wall,
    );
    room.triangles[0].material = lamp;
    let block = axis_box(
        "block",
        glam::DVec3::new(1.0, 0.5, 1.0),
        glam::DVec3::new(2.0, 1.5, 2.0),
        false,
        Material {
            reflectivity: Rgb::splat(0.625),
            ..Material::default()
        },
    );
    let mut builder = SceneBuilder::new();
    builder.add_entity(room);
    builder.add_entity(block);
    builder.build().unwrap()
}

/// An encoded 4 x 4 image of `format` with a gradient of colours.
fn image_bytes(format: image::ImageFormat) -> Vec<u8> {
    let texels: Vec<u8> = (0..16u8)
        .flat_map(|i| [i * 16, 255 - i * 16, 128])
        .collect();
    let image = image::RgbImage::from_raw(4, 4, texels).unwrap();
    let mut out = std::io::Cursor::new(Vec::new());
    image.write_to(&mut out, format).unwrap();
    out.into_inner()
}

/// `gltf` (JSON whose buffer is a data URI) with the buffer moved into
/// the file `bin`.
fn with_bin_file(gltf: &[u8], bin: &str) -> (Vec<u8>, Vec<u8>) {
    let text = String::from_utf8(gltf.to_vec()).unwrap();
    let prefix = "data:application/octet-stream;base64,";
    let start = text.find(prefix).expect("a data URI buffer");
    let end = start + text[start..].find('"').unwrap();
    let data = base64::engine::general_purpose::STANDARD
        .decode(&text[start + prefix.len()..end])
        .unwrap();
    (
        format!("{}{bin}{}", &text[..start], &text[end..]).into_bytes(),
        data,
    )
}

#[test]
fn fuzz_rrv_xml_scenes() {
    for seed in [
        "cornell-box.xml",
        "contacts.xml",
        "furnace-cube.xml",
        "lounge.xml",
        "parallel-plates.xml",
    ] {
        // Each shipped scene gets its share of the mutants.
        let read = scene_reader("s.xml", &["s.xml"]);
        let target = Target {
            name: seed,
            files: vec![file("s.xml", repo_file(&format!("scenes/{seed}")))],
            mutated: vec![0],
            read: &read,
        };
        fuzz(target, mutant_count().div_ceil(5));
    }
    // A scene whose definition comes from another file, with a camera and
    // a strip of trianglenext; mutants change either file.
    let part =
        "<objectdef>\n<triangleset name=\"strip\" reflectivity=\".5,.5,.5\" emission=\"1,1,1\">\n\
        <triangle>\n<vertex x=\"0\" y=\"0\" z=\"0\"/>\n<vertex x=\"1\" y=\"0\" z=\"0\"/>\n\
        <vertex x=\"0\" y=\"1\" z=\"0\"/>\n</triangle>\n\
        <trianglenext radiosity=\"1,2,3\">\n<vertex x=\"1\" y=\"1\" z=\"0\"/>\n</trianglenext>\n\
        <trianglenext>\n<vertex x=\"0\" y=\"2\" z=\"0\"/>\n</trianglenext>\n\
        </triangleset>\n<globe reflectivity=\".2,.3,.4\"/>\n</objectdef>\n";
    let scene = "<?xml version=\"1.0\"?>\n<scene>\n<head>\n\
        <objectdef name=\"part\" file=\"part.xml\"/>\n\
        <objectdef name=\"box\">\n<cuboid reflectivity=\".9,.9,.9\"/>\n</objectdef>\n\
        <camera eye=\"0,0,10\" target=\"0,0,0\" up=\"0,1,0\" fov=\"40\"/>\n</head>\n<body>\n\
        <translate dx=\"1\" dy=\"2\" dz=\"3\">\n<object name=\"part\"/>\n</translate>\n\
        <rotate angle=\"30\" dx=\"0\" dy=\"1\" dz=\"0\">\n<scale dx=\"2\" dy=\"2\" dz=\"2\">\n\
        <object name=\"box\"/>\n</scale>\n</rotate>\n</body>\n</scene>\n";
    let read = scene_reader("s.xml", &["s.xml", "part.xml"]);
    fuzz(
        Target {
            name: "xml-file",
            files: vec![file("s.xml", scene), file("part.xml", part)],
            mutated: vec![0, 1],
            read: &read,
        },
        mutant_count(),
    );
}

#[test]
fn fuzz_obj_and_mtl() {
    let read = scene_reader("s.obj", &["s.obj", "blender-room.mtl"]);
    fuzz(
        Target {
            name: "blender-room.obj",
            files: vec![
                file("s.obj", repo_file("scenes/blender-room.obj")),
                file("blender-room.mtl", repo_file("scenes/blender-room.mtl")),
            ],
            mutated: vec![0, 1],
            read: &read,
        },
        mutant_count(),
    );
    // What rrv's exporter writes: groups, emission, several materials.
    let (obj, mtl) = obj_with_materials(&room(), "room.mtl");
    let read = scene_reader("s.obj", &["s.obj", "room.mtl"]);
    fuzz(
        Target {
            name: "room.obj",
            files: vec![file("s.obj", obj), file("room.mtl", mtl)],
            mutated: vec![0, 1],
            read: &read,
        },
        mutant_count() / 2,
    );
}

#[test]
fn fuzz_gltf_with_data_uris_a_bin_file_and_glb() {
    let scene = room();
    let gltf = gltf_with_materials(&scene).unwrap();
    let read = scene_reader("s.gltf", &["s.gltf"]);
    fuzz(
        Target {
            name: "data-uri.gltf",
            files: vec![file("s.gltf", gltf.clone())],
            mutated: vec![0],
            read: &read,
        },
        mutant_count(),
    );
    let (json, bin) = with_bin_file(&gltf, "s.bin");
    let read = scene_reader("s.gltf", &["s.gltf", "s.bin"]);
    fuzz(
        Target {
            name: "bin-file.gltf",
            files: vec![file("s.gltf", json), file("s.bin", bin)],
            mutated: vec![0, 1],
            read: &read,
        },
        mutant_count(),
    );
    let dir = tempfile::tempdir().unwrap();
    let glb = dir.path().join("s.glb");
    let mesh = divide(&scene, f64::INFINITY).unwrap();
    let radiosity = vec![Rgb::splat(0.5); mesh.patch_count()];
    export(&mesh, &radiosity, &glb, &ExportOptions::default()).unwrap();
    let read = scene_reader("s.glb", &["s.glb"]);
    fuzz(
        Target {
            name: "s.glb",
            files: vec![file("s.glb", std::fs::read(&glb).unwrap())],
            mutated: vec![0],
            read: &read,
        },
        mutant_count(),
    );
}

#[test]
fn fuzz_ply_ascii_and_binary() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = divide(&room(), f64::INFINITY).unwrap();
    let radiosity: Vec<Rgb> = (0..mesh.patch_count())
        .map(|i| Rgb::splat(i as f64 / mesh.patch_count() as f64))
        .collect();
    let read = scene_reader("s.ply", &["s.ply"]);
    for (name, encoding) in [
        ("ascii.ply", PlyEncoding::Ascii),
        ("binary.ply", PlyEncoding::BinaryLittleEndian),
    ] {
        let path = dir.path().join(name);
        let options = ExportOptions::default().with_ply_encoding(encoding);
        export(&mesh, &radiosity, &path, &options).unwrap();
        fuzz(
            Target {
                name,
                files: vec![file("s.ply", std::fs::read(&path).unwrap())],
                mutated: vec![0],
                read: &read,
            },
            mutant_count(),
        );
    }
    // Colours by vertex (uchar) and an emission by face (float), in the
    // properties the reader knows.
    let ply = "ply\nformat ascii 1.0\ncomment by hand\nelement vertex 4\n\
        property float x\nproperty float y\nproperty float z\n\
        property uchar red\nproperty uchar green\nproperty uchar blue\n\
        element face 1\nproperty list uchar int vertex_indices\n\
        property float emission_red\nproperty float emission_green\nproperty float emission_blue\n\
        end_header\n0 0 0 255 0 0\n1 0 0 0 255 0\n1 1 0 0 0 255\n0 1 0 128 128 128\n\
        4 0 1 2 3 1 2 3\n";
    fuzz(
        Target {
            name: "colours.ply",
            files: vec![file("s.ply", ply)],
            mutated: vec![0],
            read: &read,
        },
        mutant_count() / 2,
    );
}

/// A texture judged alone: a mean colour finite and in [0, 1], or a
/// short error.
fn judge_mean(bytes: &[u8], mime: Option<&str>) -> Result<Outcome, String> {
    match mean_colour(bytes, mime) {
        Ok(c) if c.0.iter().all(|v| v.is_finite() && (0.0..=1.0).contains(v)) => Ok(Outcome::Read),
        Ok(c) => Err(format!("mean colour {c:?}")),
        Err(e) => {
            let message = chain(&e);
            if message.len() > LONGEST_MESSAGE {
                Err(format!("a message of {} bytes", message.len()))
            } else {
                Ok(Outcome::Refused)
            }
        }
    }
}

#[test]
fn fuzz_png_and_jpeg_textures() {
    for (name, format, mime) in [
        ("t.png", image::ImageFormat::Png, "image/png"),
        ("t.jpg", image::ImageFormat::Jpeg, "image/jpeg"),
    ] {
        // Decoded alone, typed and guessed.
        let read = move |dir: &Path| {
            let bytes = std::fs::read(dir.join(name)).unwrap();
            judge_mean(&bytes, Some(mime))?;
            judge_mean(&bytes, None)
        };
        let image = image_bytes(format);
        fuzz(
            Target {
                name,
                files: vec![file(name, image.clone())],
                mutated: vec![0],
                read: &read,
            },
            mutant_count(),
        );
        // Through a material: the scene reads, the texture's mean scales
        // the factor or a short notice names the texture.
        let read = move |dir: &Path| {
            let imported = load_with(&dir.join("s.obj"), None, &FileAccess::default())
                .map_err(|e| format!("a bad texture fails the scene: {}", chain(&e)))?;
            judge_scene(&imported.scene, &imported.notices)?;
            let reflectivity = imported.scene.entities[0].triangles[0]
                .material
                .reflectivity;
            if reflectivity.max_channel() > 0.5 {
                return Err(format!(
                    "the texture made the reflectivity {reflectivity:?}"
                ));
            }
            match imported.notices.iter().find(|n| !n.contains("mean colour")) {
                None => Ok(Outcome::Read),
                Some(notice) => judge_message(notice, &[name]),
            }
        };
        fuzz(
            Target {
                name: if name == "t.png" {
                    "png-material"
                } else {
                    "jpeg-material"
                },
                files: vec![
                    file(
                        "s.obj",
                        "mtllib s.mtl\nusemtl m\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
                    ),
                    file(
                        "s.mtl",
                        format!("newmtl m\nKd 0.5 0.5 0.5\nmap_Kd {name}\n"),
                    ),
                    file(name, image),
                ],
                mutated: vec![2],
                read: &read,
            },
            mutant_count() / 3,
        );
    }
}

/// A glTF triangle (its buffer a data URI) whose material's base colour
/// texture is the image file `image`.
fn gltf_with_image(image: &str) -> String {
    let positions: Vec<u8> = [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let data = base64::engine::general_purpose::STANDARD.encode(&positions);
    format!(
        r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":[{{"mesh":0}}],
"meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}},"material":0}}]}}],
"materials":[{{"pbrMetallicRoughness":{{"baseColorFactor":[0.5,0.5,0.5,1],"baseColorTexture":{{"index":0}}}}}}],
"textures":[{{"source":0}}],"images":[{{"uri":"{image}"}}],
"accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1,1,0]}}],
"bufferViews":[{{"buffer":0,"byteLength":36}}],
"buffers":[{{"byteLength":36,"uri":"data:application/octet-stream;base64,{data}"}}]}}"#
    )
}

#[test]
fn fuzz_a_gltf_texture_file() {
    let read = scene_reader("s.gltf", &["s.gltf", "t.png"]);
    fuzz(
        Target {
            name: "png-gltf",
            files: vec![
                file("s.gltf", gltf_with_image("t.png")),
                file("t.png", image_bytes(image::ImageFormat::Png)),
            ],
            mutated: vec![0, 1],
            read: &read,
        },
        mutant_count() / 2,
    );
    // The image in a buffer view of the one buffer, after the positions.
    let png = image_bytes(image::ImageFormat::Png);
    let mut data: Vec<u8> = [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    data.extend_from_slice(&png);
    let encoded = base64::engine::general_purpose::STANDARD.encode(&data);
    let json = gltf_with_image("t.png")
        .replace(
            r#""images":[{"uri":"t.png"}]"#,
            r#""images":[{"bufferView":1,"mimeType":"image/png"}]"#,
        )
        .replace(
            r#""bufferViews":[{"buffer":0,"byteLength":36}]"#,
            &format!(
                r#""bufferViews":[{{"buffer":0,"byteLength":36}},{{"buffer":0,"byteOffset":36,"byteLength":{}}}]"#,
                png.len()
            ),
        );
    let start = json.find(r#""buffers":"#).unwrap();
    let json = format!(
        r#"{}"buffers":[{{"byteLength":{},"uri":"data:application/octet-stream;base64,{encoded}"}}]}}"#,
        &json[..start],
        data.len()
    );
    let read = scene_reader("s.gltf", &["s.gltf"]);
    fuzz(
        Target {
            name: "png-view-gltf",
            files: vec![file("s.gltf", json)],
            mutated: vec![0],
            read: &read,
        },
        mutant_count() / 2,
    );
}

/// A 12-patch cube and options that cut it one patch per triangle.
fn cube_case() -> (Scene, Options) {
    let scene = cube_inward(
        2.0,
        Material {
            emission: Rgb::splat(1.0),
            reflectivity: Rgb::splat(0.5),
            ..Material::default()
        },
    );
    let options = Options::default()
        .with_patches(PatchTarget::Triangles)
        .with_spill(None);
    (scene, options)
}

/// A form-factor matrix of `n` patches: every other patch seen by 0.9 / (n - 1).
fn even_matrix(n: usize) -> CompactCsr {
    let mut offsets = vec![0];
    let mut columns = Vec::new();
    for i in 0..n {
        columns.extend((0..n as u32).filter(|&j| j as usize != i));
        offsets.push(columns.len());
    }
    let values = vec![0.9 / (n - 1) as f32; columns.len()];
    CompactCsr::try_from_parts(n, offsets, columns, values).unwrap()
}

/// Judges a matrix read: `n` square, every factor finite in [0, 1], every
/// row summing to at most 1 + the tolerance.
fn judge_matrix(matrix: &CompactCsr, n: usize) -> Result<Outcome, String> {
    if matrix.patch_count() != n {
        return Err(format!(
            "a matrix of {} patches, not {n}",
            matrix.patch_count()
        ));
    }
    let (_, _, values) = matrix.parts();
    if let Some(f) = values
        .iter()
        .find(|f| !f.is_finite() || !(0.0..=1.0).contains(*f))
    {
        return Err(format!("a factor {f}"));
    }
    let sums = matrix.row_sums();
    if let Some((i, s)) = sums
        .iter()
        .enumerate()
        .find(|(_, s)| !s.is_finite() || **s > 1.0 + ROW_SUM_TOLERANCE)
    {
        return Err(format!("row {i} sums to {s}"));
    }
    Ok(Outcome::Read)
}

#[test]
fn fuzz_matrix_market_files_and_their_patch_table() {
    let (scene, options) = cube_case();
    let seed = tempfile::tempdir().unwrap();
    let scene_path = seed.path().join("cube.xml");
    let prepared = prepare_scene(&scene_path, scene.clone(), &options).unwrap();
    let n = prepared.mesh.patch_count();
    assert_eq!(n, 12);
    let matrix = seed.path().join("f.mtx");
    save_matrix(&matrix, &even_matrix(n), &prepared.mesh).unwrap();
    let files = vec![
        file("f.mtx", std::fs::read(&matrix).unwrap()),
        file(
            "f.patches.xml",
            std::fs::read(seed.path().join("f.patches.xml")).unwrap(),
        ),
    ];
    // The reader alone.
    let read = move |dir: &Path| match load_matrix_market(&dir.join("f.mtx"), n) {
        Ok(m) => judge_matrix(&m, n),
        Err(e) => judge_error(&e, &["f.mtx"]),
    };
    fuzz(
        Target {
            name: "f.mtx",
            files: files.clone(),
            mutated: vec![0],
            read: &read,
        },
        mutant_count(),
    );
    // What `rrv compute --matrix` calls: the table checked against the
    // mesh, then the matrix loaded and made reciprocal.
    let read = |dir: &Path| {
        let options = options.clone().with_matrix(Some(dir.join("f.mtx")));
        match form_factors(&prepared, &options, RowUse::Gathering, &mut Silent) {
            Ok(f) => match f.matrix() {
                Some(m) => judge_matrix(m, n),
                None => Err("a loaded matrix is not kept as one".into()),
            },
            Err(e) => judge_error(&e, &["f.mtx", "f.patches.xml"]),
        }
    };
    fuzz(
        Target {
            name: "matrix-and-table",
            files,
            mutated: vec![0, 1],
            read: &read,
        },
        mutant_count(),
    );
}

#[test]
fn fuzz_snapshots_read_for_resume() {
    let (scene, options) = cube_case();
    let seed = tempfile::tempdir().unwrap();
    let scene_path = seed.path().join("cube.xml");
    let prepared = prepare_scene(&scene_path, scene.clone(), &options).unwrap();
    let radiosity: Vec<Rgb> = (0..prepared.mesh.patch_count())
        .map(|i| Rgb::new(1.0 + i as f64 / 8.0, 1.5, 2.0))
        .collect();
    let snapshot = seed.path().join("snap.xml");
    prepared.write_lit(&snapshot, &radiosity).unwrap();
    let read = |dir: &Path| {
        let options = options.clone().with_resume(Some(dir.join("snap.xml")));
        match prepare_scene(&scene_path, scene.clone(), &options) {
            Ok(resumed) => {
                let start = &resumed.system.initial;
                if start.len() != radiosity.len() {
                    return Err(format!("{} start values", start.len()));
                }
                match start
                    .iter()
                    .find(|c| c.0.iter().any(|v| !v.is_finite() || *v < 0.0))
                {
                    Some(c) => Err(format!("a start value {c:?}")),
                    None => Ok(Outcome::Read),
                }
            }
            Err(e) => judge_error(&e, &["snap.xml"]),
        }
    };
    fuzz(
        Target {
            name: "snapshot",
            files: vec![file("snap.xml", std::fs::read(&snapshot).unwrap())],
            mutated: vec![0],
            read: &read,
        },
        mutant_count(),
    );
}

/// Regression (the fuzz, seed 4, png-gltf mutant 2291: `"uri"` renamed):
/// an image with neither a uri nor a bufferView made the `gltf` crate
/// panic when its texture was read; and one with a bufferView but no
/// mimeType would have. Both are refused naming the image.
#[test]
fn regression_gltf_images_without_a_source_or_mime_type_are_refused() {
    let folder = Folder::new();
    let path = folder.dir.join("s.gltf");
    let base = gltf_with_image("t.png");
    let images = r#""images":[{"uri":"t.png"}]"#;
    assert!(base.contains(images));
    for (image, expected) in [
        (
            r#""images":[{"uri999":"t.png"}]"#,
            "s.gltf: images[0]: has neither a uri nor a bufferView",
        ),
        (
            r#""images":[{"bufferView":0}]"#,
            "s.gltf: images[0]: has a bufferView but no mimeType",
        ),
    ] {
        std::fs::write(&path, base.replace(images, image)).unwrap();
        let outcome = catch_unwind(|| load_with(&path, None, &FileAccess::default()));
        let message = match outcome {
            Ok(Err(e)) => chain(&e),
            Ok(Ok(_)) => panic!("{image}: read"),
            Err(_) => panic!("{image}: the reader panicked"),
        };
        assert!(message.contains(expected), "{image}: {message}");
    }
}
