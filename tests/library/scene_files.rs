//! The files a scene may make rrv read (`rrv::scene::files`): only regular
//! files under the scene's folder or an admitted one, never a FIFO or a
//! device (refused at once, not read for ever), never a URI with a scheme,
//! never quoted in an error; and the instancing bomb, refused by its count
//! before a triangle is made. Each case failed before the rule existed
//! (issue 26: a FIFO blocked, `/dev/zero` was read to 9 GB, `/etc/passwd`
//! was read and quoted, ten small files aborted at 6 GB).

use rrv::scene::files::{FileError, MAX_FILE_BYTES};
use rrv::scene::import::ImportError;
use rrv::scene::{load_with, FileAccess, SceneError, MAX_TRIANGLES};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};

const TRIANGLE_OBJ: &str = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n";

/// A FIFO at `path` (nobody ever writes to it: reading it blocks for ever).
fn fifo(path: &Path) {
    let status = std::process::Command::new("mkfifo")
        .arg(path)
        .status()
        .expect("mkfifo runs");
    assert!(status.success(), "mkfifo {}", path.display());
}

/// Loads `path` on another thread and returns what it gave, failing the
/// test if it has not returned within 20 s (a FIFO read blocks for ever,
/// `/dev/zero` is read until memory runs out).
fn load_quickly(path: &Path, access: FileAccess) -> Result<rrv::scene::Imported, SceneError> {
    let (send, receive) = mpsc::channel();
    let path = path.to_owned();
    std::thread::spawn(move || {
        let _ = send.send(load_with(&path, None, &access));
    });
    receive
        .recv_timeout(Duration::from_secs(20))
        .expect("the load returns instead of blocking or reading for ever")
}

fn load(path: &Path) -> Result<rrv::scene::Imported, SceneError> {
    load_quickly(path, FileAccess::new())
}

/// The refusal of an import reference: what it was, the name, the rule.
fn import_refusal(result: Result<rrv::scene::Imported, SceneError>) -> (String, String, FileError) {
    match result {
        Err(SceneError::Import(ImportError::Refused {
            what,
            reference,
            source,
            ..
        })) => (what.to_owned(), reference, *source),
        Err(other) => panic!("expected a refusal, got: {other}"),
        Ok(_) => panic!("expected a refusal, the scene loaded"),
    }
}

/// The refusal of an RRV XML `file=` target.
fn xml_refusal(result: Result<rrv::scene::Imported, SceneError>) -> (String, FileError, String) {
    match result {
        Err(e @ SceneError::Refused { .. }) => {
            let message = e.to_string();
            let SceneError::Refused {
                reference, source, ..
            } = e
            else {
                unreachable!()
            };
            (reference, *source, message)
        }
        Err(other) => panic!("expected a refusal, got: {other}"),
        Ok(_) => panic!("expected a refusal, the scene loaded"),
    }
}

fn obj_with_mtllib(dir: &Path, mtllib: &str) -> PathBuf {
    let path = dir.join("s.obj");
    std::fs::write(&path, format!("mtllib {mtllib}\n{TRIANGLE_OBJ}")).unwrap();
    path
}

fn obj_with_texture(dir: &Path, texture: &str) -> PathBuf {
    std::fs::write(
        dir.join("s.mtl"),
        format!("newmtl m\nKd 0.5 0.5 0.5\nmap_Kd {texture}\n"),
    )
    .unwrap();
    let path = dir.join("s.obj");
    std::fs::write(&path, format!("mtllib s.mtl\nusemtl m\n{TRIANGLE_OBJ}")).unwrap();
    path
}

fn xml_with_file(dir: &Path, file: &str) -> PathBuf {
    let path = dir.join("room.xml");
    std::fs::write(
        &path,
        format!(
            "<scene><head><objectdef name=\"o\" file=\"{file}\"/></head>\
             <body><object name=\"o\"/></body></scene>"
        ),
    )
    .unwrap();
    path
}

/// A glTF triangle (data URI buffer) whose material's texture is the
/// image `image_uri`, and, with `buffer_uri`, a second buffer there.
fn gltf(dir: &Path, image_uri: &str, buffer_uri: Option<&str>) -> PathBuf {
    use base64::Engine as _;
    let positions: Vec<u8> = [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let data = base64::engine::general_purpose::STANDARD.encode(&positions);
    let extra = buffer_uri.map_or(String::new(), |uri| {
        format!(r#",{{"byteLength":4,"uri":"{uri}"}}"#)
    });
    let text = format!(
        r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":[{{"mesh":0}}],
        "meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}},"material":0}}]}}],
        "materials":[{{"pbrMetallicRoughness":{{"baseColorFactor":[0.5,0.5,0.5,1],"baseColorTexture":{{"index":0}}}}}}],
        "textures":[{{"source":0}}],"images":[{{"uri":"{image_uri}"}}],
        "accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1,1,0]}}],
        "bufferViews":[{{"buffer":0,"byteLength":36}}],
        "buffers":[{{"byteLength":36,"uri":"data:application/octet-stream;base64,{data}"}}{extra}]}}"#
    );
    let path = dir.join("s.gltf");
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn a_fifo_named_by_any_reader_is_refused_at_once_not_read() {
    let dir = tempfile::tempdir().unwrap();
    fifo(&dir.path().join("pipe"));

    let (what, reference, source) = import_refusal(load(&obj_with_mtllib(dir.path(), "pipe")));
    assert_eq!(
        (what.as_str(), reference.as_str()),
        ("material library", "pipe")
    );
    assert!(
        matches!(source, FileError::NotRegular { kind: "a FIFO", .. }),
        "{source}"
    );

    let (what, _, source) = import_refusal(load(&obj_with_texture(dir.path(), "pipe")));
    assert_eq!(what, "texture");
    assert!(matches!(source, FileError::NotRegular { .. }), "{source}");

    let (what, _, source) = import_refusal(load(&gltf(dir.path(), "pipe", None)));
    assert_eq!(what, "image");
    assert!(matches!(source, FileError::NotRegular { .. }), "{source}");

    let (what, _, source) = import_refusal(load(&gltf(dir.path(), "x.png", Some("pipe"))));
    assert_eq!(what, "buffer");
    assert!(matches!(source, FileError::NotRegular { .. }), "{source}");

    let (reference, source, message) = xml_refusal(load(&xml_with_file(dir.path(), "pipe")));
    assert_eq!(reference, "pipe");
    assert!(matches!(source, FileError::NotRegular { .. }), "{source}");
    assert!(
        message.contains("room.xml:1:") && message.contains("is a FIFO, not a regular file"),
        "{message}"
    );

    // The scene file itself.
    match load(&dir.path().join("pipe")) {
        Err(SceneError::File(e)) if matches!(*e, FileError::NotRegular { kind: "a FIFO", .. }) => {}
        other => panic!("expected the scene FIFO refused, got {:?}", other.err()),
    }
}

/// Writes a scene in a folder that names a file, and returns its path.
type SceneNaming = fn(&Path, &str) -> PathBuf;

#[test]
fn devices_are_refused_by_name_and_by_type() {
    if !Path::new("/dev/zero").exists() {
        eprintln!("skipped: no /dev/zero on this machine");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    // Named directly: outside the scene's folder.
    let scenes: [(SceneNaming, &str); 3] = [
        (obj_with_mtllib, "material library"),
        (obj_with_texture, "texture"),
        (|dir, name| gltf(dir, name, None), "image"),
    ];
    for (scene, what) in scenes {
        let (found, reference, source) = import_refusal(load(&scene(dir.path(), "/dev/zero")));
        assert_eq!((found.as_str(), reference.as_str()), (what, "/dev/zero"));
        assert!(matches!(source, FileError::Outside { .. }), "{source}");
    }
    let (_, source, _) = xml_refusal(load(&xml_with_file(dir.path(), "/dev/zero")));
    assert!(matches!(source, FileError::Outside { .. }), "{source}");
    // Through a link inside the folder, with /dev admitted: the type.
    std::os::unix::fs::symlink("/dev/zero", dir.path().join("zero.mtl")).unwrap();
    let admitted = FileAccess::new().allowing(Path::new("/dev")).unwrap();
    let path = obj_with_mtllib(dir.path(), "zero.mtl");
    let (_, _, source) = import_refusal(load_quickly(&path, admitted.clone()));
    assert!(
        matches!(
            source,
            FileError::NotRegular {
                kind: "a character device",
                ..
            }
        ),
        "{source}"
    );
    // The scene file itself.
    match load_quickly(Path::new("/dev/zero"), FileAccess::new()) {
        Err(SceneError::File(e)) if matches!(*e, FileError::NotRegular { .. }) => {}
        other => panic!("expected /dev/zero refused, got {:?}", other.err()),
    }
}

/// A file outside the scene's folder whose text, were it read, would be
/// quoted by the error it causes.
fn secret(outside: &Path) -> PathBuf {
    let path = outside.join("secret.mtl");
    std::fs::write(&path, "newmtl SECRET_NAME_29811\nKd 9 9 9\n").unwrap();
    path
}

fn assert_quotes_nothing(message: &str) {
    assert!(!message.contains("SECRET"), "{message}");
    assert!(!message.contains("9,9,9"), "{message}");
}

#[test]
fn files_outside_the_folder_are_refused_and_never_quoted() {
    let dir = tempfile::tempdir().unwrap();
    let outside = tempfile::tempdir().unwrap();
    let secret = secret(outside.path());
    let depth = dir.path().components().count();
    let climb = format!("{}{}", "../".repeat(depth + 2), secret.display());
    let absolute = secret.display().to_string();
    std::os::unix::fs::symlink(&secret, dir.path().join("link.mtl")).unwrap();
    for name in [climb.as_str(), absolute.as_str(), "link.mtl"] {
        let result = load(&obj_with_mtllib(dir.path(), name));
        let message = result.as_ref().err().map(|e| e.to_string()).unwrap();
        let (_, reference, source) = import_refusal(result);
        assert_eq!(reference, name);
        match &source {
            FileError::Outside { file, folders } => {
                assert_eq!(file, &secret.canonicalize().unwrap(), "{name}");
                assert_eq!(folders[0], dir.path().canonicalize().unwrap());
            }
            other => panic!("{name}: expected outside, got {other}"),
        }
        assert!(
            message.starts_with(&format!(
                "{}:1: material library",
                dir.path().join("s.obj").display()
            )),
            "{message}"
        );
        assert!(message.contains("--allow-path"), "{message}");
        assert_quotes_nothing(&message);
    }
    // glTF buffers and images, and RRV XML targets, by the same rule; the
    // size of an outside file is not said either ("holds only 631 bytes").
    let result = load(&gltf(dir.path(), "x.png", Some(&climb)));
    let message = result.as_ref().err().map(|e| e.to_string()).unwrap();
    let (what, _, source) = import_refusal(result);
    assert_eq!(what, "buffer");
    assert!(matches!(source, FileError::Outside { .. }), "{source}");
    assert!(!message.contains("holds only"), "{message}");
    let (what, _, source) = import_refusal(load(&gltf(dir.path(), "link.mtl", None)));
    assert_eq!(what, "image");
    assert!(matches!(source, FileError::Outside { .. }), "{source}");
    let (_, source, message) = xml_refusal(load(&xml_with_file(dir.path(), &climb)));
    assert!(matches!(source, FileError::Outside { .. }), "{source}");
    assert_quotes_nothing(&message);
}

#[test]
fn an_admitted_folder_lets_its_files_in() {
    let dir = tempfile::tempdir().unwrap();
    let outside = tempfile::tempdir().unwrap();
    std::fs::write(
        outside.path().join("grey.mtl"),
        "newmtl grey\nKd 0.25 0.25 0.25\n",
    )
    .unwrap();
    let name = outside.path().join("grey.mtl").display().to_string();
    let path = dir.path().join("s.obj");
    std::fs::write(&path, format!("mtllib {name}\nusemtl grey\n{TRIANGLE_OBJ}")).unwrap();
    let (_, _, source) = import_refusal(load(&path));
    assert!(matches!(source, FileError::Outside { .. }), "{source}");
    let admitted = FileAccess::new().allowing(outside.path()).unwrap();
    let imported = load_quickly(&path, admitted).unwrap();
    let material = imported.scene.entities[0].triangles[0].material;
    assert_eq!(material.reflectivity, rrv::scene::Rgb::splat(0.25));
    // A folder that is not one cannot be admitted.
    assert!(FileAccess::new()
        .allowing(&outside.path().join("grey.mtl"))
        .is_err());
}

#[test]
fn uris_with_a_scheme_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    for uri in [
        "http://example.com/t.png",
        "file:///etc/passwd",
        "https://example.com/b.bin",
    ] {
        let scheme = uri.split(':').next().unwrap();
        for buffer in [false, true] {
            let path = if buffer {
                gltf(dir.path(), "x.png", Some(uri))
            } else {
                gltf(dir.path(), uri, None)
            };
            let result = load(&path);
            let message = result.as_ref().err().map(|e| e.to_string()).unwrap();
            let (what, reference, source) = import_refusal(result);
            assert_eq!(what, if buffer { "buffer" } else { "image" });
            assert_eq!(reference, uri);
            match source {
                FileError::Scheme { scheme: found } => assert_eq!(found, scheme),
                other => panic!("{uri}: expected a scheme refusal, got {other}"),
            }
            assert!(
                message.contains(&format!("the URI scheme \"{scheme}:\" is not read")),
                "{message}"
            );
        }
    }
    // A relative URI's escapes are decoded: "a%20b.png" is "a b.png".
    std::fs::write(dir.path().join("a b.bin"), [0u8; 4]).unwrap();
    let imported = load(&gltf(dir.path(), "x.png", Some("a%20b.bin"))).unwrap();
    assert!(
        imported
            .notices
            .iter()
            .any(|n| n.contains("x.png cannot be read")),
        "{:?}",
        imported.notices
    );
}

#[test]
fn references_inside_the_folder_still_load() {
    // Subfolders, `..` that stays inside, and a link inside to a file
    // inside are all admitted.
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("materials")).unwrap();
    std::fs::write(
        dir.path().join("materials/grey.mtl"),
        "newmtl grey\nKd 0.25 0.25 0.25\n",
    )
    .unwrap();
    std::os::unix::fs::symlink("materials/grey.mtl", dir.path().join("link.mtl")).unwrap();
    for name in [
        "materials/grey.mtl",
        "materials/../materials/grey.mtl",
        "link.mtl",
    ] {
        let path = dir.path().join("s.obj");
        std::fs::write(&path, format!("mtllib {name}\nusemtl grey\n{TRIANGLE_OBJ}")).unwrap();
        let imported = load(&path).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(
            imported.scene.entities[0].triangles[0]
                .material
                .reflectivity,
            rrv::scene::Rgb::splat(0.25),
            "{name}"
        );
    }
}

#[test]
fn the_file_limit_is_stated() {
    assert_eq!(MAX_FILE_BYTES, 2 << 30);
    let e = FileError::TooLarge {
        file: "big.bin".into(),
        limit: MAX_FILE_BYTES,
    };
    assert_eq!(
        e.to_string(),
        "big.bin is larger than the limit of 2147483648 bytes a scene reader reads"
    );
}

/// Ten files, each instancing the one before ten times: 3520 * 10^9
/// teapot triangles from a few hundred bytes each.
fn instancing_bomb(dir: &Path) -> PathBuf {
    std::fs::write(
        dir.join("level0.xml"),
        "<scene><head><objectdef name=\"p\"><teapot reflectivity=\".5,.5,.5\"/></objectdef>\
         </head><body><object name=\"p\"/></body></scene>",
    )
    .unwrap();
    for level in 1..10 {
        let body: String = (0..10)
            .map(|i| {
                format!(
                    "<translate dx=\"{}\"><object name=\"p\"/></translate>",
                    4 * i
                )
            })
            .collect();
        std::fs::write(
            dir.join(format!("level{level}.xml")),
            format!(
                "<scene><head><objectdef name=\"p\" file=\"level{}.xml\"/></head><body>{body}</body></scene>",
                level - 1
            ),
        )
        .unwrap();
    }
    dir.join("level9.xml")
}

#[test]
fn the_instancing_bomb_is_refused_by_its_count_before_anything_is_made() {
    let dir = tempfile::tempdir().unwrap();
    let top = instancing_bomb(dir.path());
    let start = Instant::now();
    let result = load(&top);
    let elapsed = start.elapsed();
    match &result {
        Err(SceneError::TooManyTriangles { at, count, limit }) => {
            assert_eq!(*limit, MAX_TRIANGLES);
            assert!(*count > MAX_TRIANGLES as u64);
            // Level 5 is the first to pass the limit: each of its
            // instances of level 4 is 35.2 M, the second passes 50 M.
            assert_eq!(at.path, dir.path().join("level5.xml"));
            assert_eq!(*count, 70_400_000, "{at}");
        }
        Err(e) => panic!("expected the bound, got {e}"),
        Ok(_) => panic!("the bomb loaded"),
    }
    let message = result.err().unwrap().to_string();
    assert!(
        message.contains("level5.xml:1:") && message.contains("more than the limit of 50000000"),
        "{message}"
    );
    // Counted from the elements: nothing of 50 M triangles was made.
    assert!(elapsed < Duration::from_secs(5), "{elapsed:?}");
    // A level well below the limit still loads (35,200 triangles).
    let scene = load(&dir.path().join("level1.xml")).unwrap().scene;
    assert_eq!(scene.entities.len(), 10);
}

#[test]
fn many_instances_in_one_file_are_refused_by_their_count() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("flat.xml");
    // 100,000 teapots of 3520 triangles: 352 M.
    std::fs::write(
        &path,
        format!(
            "<scene><head><objectdef name=\"t\"><teapot/></objectdef></head><body>{}</body></scene>",
            "<object name=\"t\"/>".repeat(100_000)
        ),
    )
    .unwrap();
    let start = Instant::now();
    match load(&path) {
        Err(SceneError::TooManyTriangles { count, limit, .. }) => {
            assert_eq!(limit, MAX_TRIANGLES);
            assert!(count > MAX_TRIANGLES as u64);
        }
        other => panic!("expected the bound, got {:?}", other.err()),
    }
    assert!(start.elapsed() < Duration::from_secs(5));
    // Definitions are bounded too: 100,000 teapots in one objectdef.
    std::fs::write(
        &path,
        format!(
            "<scene><head><objectdef name=\"t\">{}</objectdef></head><body/></scene>",
            "<teapot/>".repeat(100_000)
        ),
    )
    .unwrap();
    match load(&path) {
        Err(SceneError::TooManyTriangles { limit, .. }) => assert_eq!(limit, MAX_TRIANGLES),
        other => panic!("expected the bound, got {:?}", other.err()),
    }
}

/// The longest message a reader may print for one problem here.
const SHORT: usize = 1000;

#[test]
fn long_names_and_details_are_cut_in_messages() {
    let dir = tempfile::tempdir().unwrap();
    let long = "n".repeat(100_000);
    // A long glTF URI (a buffer file that does not exist).
    let message = load(&gltf(dir.path(), "x.png", Some(&long)))
        .err()
        .unwrap()
        .to_string();
    assert!(message.len() < SHORT, "{} bytes", message.len());
    assert!(message.contains("buffer file"), "{}", &message[..200]);
    // A long PLY header line.
    let path = dir.path().join("s.ply");
    std::fs::write(
        &path,
        format!("ply\nformat ascii 1.0\nelement vertex 3\nproperty {long} x\nend_header\n"),
    )
    .unwrap();
    let message = load(&path).err().unwrap().to_string();
    assert!(message.len() < SHORT, "{} bytes", message.len());
    assert!(message.contains("unknown type"), "{}", &message[..200]);
    // A long OBJ material name: in the notice it is undefined, and in the
    // error of a material library that defines it wrongly.
    let path = dir.path().join("s.obj");
    std::fs::write(&path, format!("usemtl {long}\n{TRIANGLE_OBJ}")).unwrap();
    let imported = load(&path).unwrap();
    assert!(imported.notices.iter().all(|n| n.len() < SHORT));
    assert!(imported
        .notices
        .iter()
        .any(|n| n.contains("is not defined")));
    std::fs::write(
        dir.path().join("s.mtl"),
        format!("newmtl {long}\nKd 2 2 2\n"),
    )
    .unwrap();
    std::fs::write(&path, format!("mtllib s.mtl\n{TRIANGLE_OBJ}")).unwrap();
    let message = load(&path).err().unwrap().to_string();
    assert!(message.len() < SHORT, "{} bytes", message.len());
    assert!(message.contains("is above 1"), "{}", &message[..200]);
    // A glTF JSON type error quoting a long string.
    let path = dir.path().join("t.gltf");
    std::fs::write(
        &path,
        format!(r#"{{"asset":{{"version":"2.0"}},"scenes":"{long}"}}"#),
    )
    .unwrap();
    let message = load(&path).err().unwrap().to_string();
    assert!(message.len() < SHORT, "{} bytes", message.len());
    assert!(message.contains("not glTF JSON"), "{}", &message[..200]);
    // A long URI scheme.
    let message = load(&gltf(dir.path(), &format!("{long}:x"), None))
        .err()
        .unwrap()
        .to_string();
    assert!(message.len() < SHORT, "{} bytes", message.len());
}
