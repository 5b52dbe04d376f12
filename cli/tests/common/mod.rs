//! What the binary's tests share: a child killed when dropped, `tenon sim-robot` on a free
//! loopback port, the trained fixtures, temporary folders, `tenon` run to its end.
// Each test file compiles its own copy of this module and uses only part of it.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The trained skills the tests run (testdata/skills/README.md).
pub fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../testdata/skills")
        .join(format!("{name}.safetensors"))
}

/// A new, empty temporary folder for test file `file`'s test `tag`.
pub fn temp(file: &str, tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("tenon-{file}-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

/// `tenon ARGS` run to its end.
pub fn tenon(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tenon"))
        .args(args)
        .output()
        .expect("run tenon")
}

/// Kills its process when dropped, so a failing test leaves nothing behind.
pub struct Proc(pub Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `tenon sim-robot` on a free loopback port with `args`, and the address it printed.
pub fn emulator(args: &[&str]) -> (Proc, String) {
    let mut emulator = Proc(
        Command::new(env!("CARGO_BIN_EXE_tenon"))
            .args(["sim-robot", "--bind", "127.0.0.1:0"])
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("start tenon sim-robot"),
    );
    let stdout = emulator.0.stdout.take().expect("its stdout");
    let mut line = String::new();
    std::io::BufRead::read_line(&mut std::io::BufReader::new(stdout), &mut line).expect("a line");
    let addr = line
        .trim()
        .strip_prefix("sim-robot listening on ")
        .unwrap_or_else(|| panic!("{line:?}"))
        .to_string();
    (emulator, addr)
}

/// The episode ids an actor's debug log says it completed.
pub fn completed_in(log: &std::path::Path) -> Vec<u64> {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    text.lines()
        .filter(|l| l.contains("episode completed"))
        .filter_map(|l| number_after(l, "episode="))
        .collect()
}

/// The number a log line gives after `key` (e.g. `episode=`), if any.
pub fn number_after(line: &str, key: &str) -> Option<u64> {
    let at = line.find(key)? + key.len();
    line[at..]
        .chars()
        .take_while(char::is_ascii_digit)
        .collect::<String>()
        .parse()
        .ok()
}

/// Waits up to `seconds` for a process to end; its exit status.
pub fn wait_exit(p: &mut Proc, seconds: u64, what: &str) -> std::process::ExitStatus {
    let deadline = Instant::now() + Duration::from_secs(seconds);
    loop {
        if let Some(status) = p.0.try_wait().expect("try_wait") {
            return status;
        }
        assert!(Instant::now() < deadline, "{what} did not end");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A fresh directory for a test's files, with the learner's checkpoint and the actor's spool
/// paths in it.
pub struct Scratch {
    pub dir: std::path::PathBuf,
    pub ckpt: std::path::PathBuf,
    pub ckpt_s: String,
    pub spool_s: String,
}

impl Scratch {
    pub fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("tenon-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("dir");
        let ckpt = dir.join("learner.ckpt");
        Self {
            ckpt_s: ckpt.to_string_lossy().to_string(),
            spool_s: dir.join("spool").to_string_lossy().to_string(),
            ckpt,
            dir,
        }
    }
}
