//! `tenon-edge`, the binary for the cell's own computer: bad checkpoints and settings are
//! one-line errors with exit status 2, a robot that does not answer is exit status 1, and its
//! benchmark prints one JSON line. (Its trials against `tenon sim-robot`, natively and as the
//! aarch64 build under qemu, are `.ci/edge`'s: this crate links no simulator.)

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use protocol::Skill;
use protocol::wire::NetworkShape;
use skills::network::QNetwork;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../testdata/skills")
        .join(format!("{name}.safetensors"))
}

fn edge(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tenon-edge"))
        .args(args)
        .output()
        .expect("run tenon-edge")
}

fn one_error_line(o: &Output, status: i32, names: &str) {
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(status), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    let lines: Vec<&str> = stderr.lines().collect();
    assert_eq!(lines.len(), 1, "one line: {stderr}");
    assert!(lines[0].starts_with("tenon-edge: "), "{stderr}");
    assert!(lines[0].contains(names), "names {names}: {stderr}");
}

#[test]
fn bad_checkpoints_and_settings_are_one_line_errors_with_status_2() {
    let dir = std::env::temp_dir().join(format!("tenon-edge-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let good = std::fs::read(fixture("insertion")).expect("the fixture");
    let mut nan = QNetwork::random(NetworkShape::paper(Skill::Insertion), 2)
        .expect("network")
        .to_safetensors()
        .expect("bytes");
    // The last four bytes are the head's last bias: make it NaN.
    let n = nan.len();
    nan[n - 4..].copy_from_slice(&f32::NAN.to_le_bytes());
    let files = [
        ("truncated", good[..good.len() - 100].to_vec()),
        ("nan", nan),
        (
            "wrong-shape",
            std::fs::read(fixture("search")).expect("fixture"),
        ),
    ];
    let search = fixture("search");
    let search = search.to_str().expect("path");
    for (what, bytes) in files {
        let p = dir.join(format!("{what}.safetensors"));
        std::fs::write(&p, bytes).expect("write");
        let p = p.to_str().expect("path");
        let o = edge(&[
            "run",
            "--robot",
            "udp://127.0.0.1:9",
            "--search",
            search,
            "--insertion",
            p,
        ]);
        one_error_line(&o, 2, p);
        one_error_line(&edge(&["bench", "--insertion", p]), 2, p);
    }
    let insertion = fixture("insertion");
    let insertion = insertion.to_str().expect("path");
    let o = edge(&[
        "run",
        "--robot",
        "tcp://x",
        "--search",
        search,
        "--insertion",
        insertion,
    ]);
    one_error_line(&o, 2, "--robot");
    let o = edge(&[
        "run",
        "--robot",
        "udp://127.0.0.1:9",
        "--search",
        search,
        "--insertion",
        insertion,
        "--trials",
        "0",
    ]);
    one_error_line(&o, 2, "--trials");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_robot_that_does_not_answer_is_status_1() {
    // Nothing answers on a port this test bound and never reads.
    let silent = std::net::UdpSocket::bind("127.0.0.1:0").expect("a port");
    let robot = format!("udp://{}", silent.local_addr().expect("address"));
    let (s, i) = (fixture("search"), fixture("insertion"));
    let o = edge(&[
        "run",
        "--robot",
        &robot,
        "--search",
        s.to_str().expect("path"),
        "--insertion",
        i.to_str().expect("path"),
    ]);
    one_error_line(&o, 1, "connecting to the robot");
}

#[test]
fn the_benchmark_is_one_json_line() {
    let i = fixture("insertion");
    let o = edge(&[
        "bench",
        "--insertion",
        i.to_str().expect("path"),
        "--steps",
        "600",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    assert_eq!(text.lines().count(), 1, "{text}");
    let v: serde_json::Value = serde_json::from_str(&text).expect("JSON");
    assert_eq!(v["bench"], "policy");
    assert_eq!(v["network"]["actions"], 5);
    assert!(v["act_us"].as_f64().is_some_and(|t| t > 0.0), "{v}");
    assert!(
        v["act_us_symmetric"].as_f64().is_some_and(|t| t > 0.0),
        "{v}"
    );
}
