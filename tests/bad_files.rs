//! Crafted bad files given to `neat-rt export`, `infer` and `bev`: sizes a
//! file claims are refused before anything is allocated for them. Each case
//! exits non-zero without a panic, with an error naming the file and what is
//! wrong.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

const BIN: &str = env!("CARGO_BIN_EXE_neat-rt");

fn image(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/images")
        .join(name)
}

/// A small seeded model (crop 64, 2x2 anchors), exported once for this file.
fn model() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let tmp = common::scratch_dir("bad_files");
        let cfg = tmp.join("small.toml");
        std::fs::write(&cfg, "crop_px = 64\nvert_anchors = 2\nhorz_anchors = 2\n").unwrap();
        let args = [
            "--seed".as_ref(),
            "1".as_ref(),
            "--config".as_ref(),
            cfg.as_os_str(),
        ];
        common::export_model(&args, &tmp.join("model"))
    })
}

fn run(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(BIN).args(args).output().unwrap()
}

fn assert_refused(out: &Output, needles: &[&str]) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "expected failure: {err}");
    assert!(!err.contains("panicked"), "panicked: {err}");
    for n in needles {
        assert!(err.contains(n), "stderr does not name {n:?}: {err}");
    }
}

fn crc32(bytes: &[u8]) -> u32 {
    let mut c = 0xffff_ffffu32;
    for &b in bytes {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xedb8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

/// A PNG whose header claims `w` x `h` 8-bit RGB pixels, with one tiny IDAT.
fn png_claiming(w: u32, h: u32) -> Vec<u8> {
    fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
        out.extend((data.len() as u32).to_be_bytes());
        let start = out.len();
        out.extend(kind);
        out.extend(data);
        let crc = crc32(&out[start..]);
        out.extend(crc.to_be_bytes());
    }
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = Vec::new();
    ihdr.extend(w.to_be_bytes());
    ihdr.extend(h.to_be_bytes());
    ihdr.extend([8, 2, 0, 0, 0]);
    chunk(&mut png, b"IHDR", &ihdr);
    chunk(
        &mut png,
        b"IDAT",
        &[0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01],
    );
    chunk(&mut png, b"IEND", &[]);
    png
}

/// A zip archive of stored (uncompressed) entries, as torch.save writes.
fn zip_stored(entries: &[(&str, &[u8])]) -> Vec<u8> {
    let mut out = Vec::new();
    let mut central = Vec::new();
    for (name, data) in entries {
        let offset = out.len() as u32;
        let crc = crc32(data);
        let mut head = Vec::new();
        head.extend(20u16.to_le_bytes()); // version needed
        head.extend(0u16.to_le_bytes()); // flags
        head.extend(0u16.to_le_bytes()); // stored
        head.extend(0u32.to_le_bytes()); // time, date
        head.extend(crc.to_le_bytes());
        head.extend((data.len() as u32).to_le_bytes());
        head.extend((data.len() as u32).to_le_bytes());
        head.extend((name.len() as u16).to_le_bytes());
        head.extend(0u16.to_le_bytes()); // extra
        out.extend(0x0403_4b50u32.to_le_bytes());
        out.extend(&head);
        out.extend(name.as_bytes());
        out.extend(*data);
        central.extend(0x0201_4b50u32.to_le_bytes());
        central.extend(20u16.to_le_bytes()); // version made by
        central.extend(&head);
        central.extend(0u16.to_le_bytes()); // comment
        central.extend(0u16.to_le_bytes()); // disk
        central.extend(0u16.to_le_bytes()); // internal attributes
        central.extend(0u32.to_le_bytes()); // external attributes
        central.extend(offset.to_le_bytes());
        central.extend(name.as_bytes());
    }
    let cd_offset = out.len() as u32;
    out.extend(&central);
    out.extend(0x0605_4b50u32.to_le_bytes());
    out.extend(0u16.to_le_bytes());
    out.extend(0u16.to_le_bytes());
    out.extend((entries.len() as u16).to_le_bytes());
    out.extend((entries.len() as u16).to_le_bytes());
    out.extend((central.len() as u32).to_le_bytes());
    out.extend(cd_offset.to_le_bytes());
    out.extend(0u16.to_le_bytes());
    out
}

/// A torch.save checkpoint holding one float32 tensor `key` of `shape`
/// (contiguous) over a storage declared to hold `storage_numel` floats, of
/// which the file holds 16.
fn pth_claiming(key: &str, shape: &[u64], storage_numel: u64) -> Vec<u8> {
    fn unicode(p: &mut Vec<u8>, s: &str) {
        p.push(b'X');
        p.extend((s.len() as u32).to_le_bytes());
        p.extend(s.as_bytes());
    }
    fn long(p: &mut Vec<u8>, v: u64) {
        if let Ok(v) = i32::try_from(v) {
            p.push(b'J'); // BININT
            p.extend(v.to_le_bytes());
        } else {
            p.push(0x8a); // LONG1
            p.push(8);
            p.extend(v.to_le_bytes());
        }
    }
    let mut p = vec![0x80, 2, b'}', b'('];
    unicode(&mut p, key);
    p.extend(b"ctorch._utils\n_rebuild_tensor_v2\n(");
    p.push(b'(');
    unicode(&mut p, "storage");
    p.extend(b"ctorch\nFloatStorage\n");
    unicode(&mut p, "0");
    unicode(&mut p, "cpu");
    long(&mut p, storage_numel);
    p.extend(b"tQ"); // the storage tuple, persistent id
    p.extend([b'K', 0]); // storage offset
    p.push(b'(');
    for &d in shape {
        long(&mut p, d);
    }
    p.push(b't');
    p.push(b'(');
    let mut stride = 1u64;
    let mut strides = Vec::new();
    for &d in shape.iter().rev() {
        strides.push(stride);
        stride = stride.wrapping_mul(d);
    }
    for s in strides.iter().rev() {
        long(&mut p, *s);
    }
    p.push(b't');
    p.push(0x89); // requires_grad False
    p.extend(b"ccollections\nOrderedDict\n)R");
    p.extend(b"tRu.");
    let data = [0u8; 64];
    zip_stored(&[
        ("archive/data.pkl", &p),
        ("archive/data/0", &data),
        ("archive/version", b"3\n"),
    ])
}

fn infer_args<'a>(model: &'a Path, images: [&'a Path; 3]) -> Vec<&'a std::ffi::OsStr> {
    let mut a: Vec<&std::ffi::OsStr> = vec!["infer".as_ref(), "--model".as_ref(), model.as_ref()];
    for (flag, img) in ["--front", "--left", "--right"].iter().zip(images) {
        a.push(flag.as_ref());
        a.push(img.as_ref());
    }
    a.extend(["--speed", "4.2", "--target", "1.5,-12"].map(std::ffi::OsStr::new));
    a
}

#[test]
fn png_header_claiming_a_huge_image_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let huge = tmp.path().join("huge.png");
    std::fs::write(&huge, png_claiming(100_000, 100_000)).unwrap();
    let (f, r) = (image("front.png"), image("right.png"));
    let out = run(&infer_args(model(), [&f, &huge, &r]));
    assert_refused(&out, &["huge.png", "100000x100000", "MAX_IMAGE_SIDE_PX"]);

    let bev_out = tmp.path().join("bev");
    let mut args = infer_args(model(), [&huge, &f, &r]);
    args[0] = "bev".as_ref();
    args.extend([
        "--res".as_ref(),
        "8".as_ref(),
        "--out".as_ref(),
        bev_out.as_os_str(),
    ]);
    assert_refused(&run(&args), &["huge.png", "100000x100000"]);
    assert!(!bev_out.exists(), "bev writes nothing on error");
}

#[test]
fn recorded_frame_claiming_a_huge_image_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let route = tmp.path().join("route");
    for d in ["rgb_front", "rgb_left", "rgb_right", "measurements"] {
        std::fs::create_dir_all(route.join(d)).unwrap();
    }
    for d in ["rgb_front", "rgb_right"] {
        std::fs::copy(image("front.png"), route.join(d).join("0000.png")).unwrap();
    }
    std::fs::write(
        route.join("rgb_left/0000.png"),
        png_claiming(60_000, 60_000),
    )
    .unwrap();
    std::fs::write(
        route.join("measurements/0000.json"),
        r#"{"x": 1.0, "y": 2.0, "theta": 0.0, "speed": 1.0, "x_command": 1.0, "y_command": 12.0}"#,
    )
    .unwrap();
    let args: Vec<&std::ffi::OsStr> = vec![
        "infer".as_ref(),
        "--model".as_ref(),
        model().as_os_str(),
        "--dataset".as_ref(),
        route.as_os_str(),
        "--frames".as_ref(),
        "0..1".as_ref(),
    ];
    assert_refused(&run(&args), &["rgb_left/0000.png", "60000x60000"]);
}

fn export_checkpoint(pth: &Path, out: &Path) -> Output {
    run(&[
        "export".as_ref(),
        "--encoder-checkpoint".as_ref(),
        pth.as_os_str(),
        "--decoder-checkpoint".as_ref(),
        pth.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ])
}

#[test]
fn checkpoint_with_a_huge_tensor_shape_is_refused_before_reading() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("model");
    let key = "img_emb.features.conv1.weight";
    // 1e14 elements (398 TB): the shape differs from the expected one.
    let pth = tmp.path().join("huge_shape.pth");
    let shape = [46_340, 46_340, 46_340, 1];
    std::fs::write(&pth, pth_claiming(key, &shape, 1 << 50)).unwrap();
    let e = export_checkpoint(&pth, &out);
    assert_refused(&e, &["huge_shape.pth", key, "[64, 3, 7, 7]", "46340"]);
    // The expected shape over a storage the file cannot hold.
    let pth = tmp.path().join("huge_storage.pth");
    std::fs::write(&pth, pth_claiming(key, &[64, 3, 7, 7], 1 << 40)).unwrap();
    let e = export_checkpoint(&pth, &out);
    assert_refused(&e, &["huge_storage.pth", key, "storage"]);
    assert!(!out.exists(), "nothing written");
}

#[test]
fn config_with_a_huge_grid_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("huge.toml");
    std::fs::write(
        &cfg,
        "light_x_steps = 100000000\nlight_y_steps = 100000000\n",
    )
    .unwrap();
    let out = tmp.path().join("model");
    let e = run(&[
        "export".as_ref(),
        "--seed".as_ref(),
        "1".as_ref(),
        "--config".as_ref(),
        cfg.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ]);
    assert_refused(&e, &["light_x_steps", "1..=64"]);
    assert!(!out.exists());
}
