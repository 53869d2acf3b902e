//! Helpers shared by the OpenIGTLink peer tests (`drivers/tests/igtl_*.rs`): starting the pyigtl and
//! reference-library peers, reading their JSON lines, comparing what they decoded.
//!
//! A missing peer is a test failure that says what to install, never a silent pass.
#![allow(dead_code, clippy::unwrap_used, clippy::missing_panics_doc)]

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

use serde_json::Value;

/// How long a test waits for a peer's next line before failing.
pub const PEER_TIMEOUT: Duration = Duration::from_secs(20);

/// The folder of the peer sources (this file is also used by the root package's tests).
pub fn peers_dir() -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let own = root.join("tests").join("peers");
    if own.join("igtl_pyigtl_peer.py").is_file() {
        own
    } else {
        root.join("drivers").join("tests").join("peers")
    }
}

/// A port that was free a moment ago (peers that cannot bind port 0 get one this way).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The Python interpreter with pyigtl, or a panic saying how to get it.
pub fn python() -> String {
    static CHECKED: OnceLock<String> = OnceLock::new();
    CHECKED
        .get_or_init(|| {
            let python = std::env::var("PYTHON").unwrap_or_else(|_| "python3".to_owned());
            let ok = Command::new(&python)
                .args(["-c", "import pyigtl, numpy, crcmod"])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .status()
                .is_ok_and(|s| s.success());
            assert!(
                ok,
                "the pyigtl peer needs Python with pyigtl and numpy: run scripts/setup.sh \
                 (or `{python} -m pip install pyigtl numpy`)"
            );
            python
        })
        .clone()
}

/// Compiler flags for the OpenIGTLink reference library: `pkg-config` first, else the installed `CMake` config.
fn openigtlink_flags() -> Result<(Vec<String>, Vec<String>), String> {
    for name in ["openigtlink", "OpenIGTLink"] {
        if let Ok(out) = Command::new("pkg-config")
            .args(["--cflags", "--libs", name])
            .output()
            && out.status.success()
        {
            let flags: Vec<String> = String::from_utf8_lossy(&out.stdout)
                .split_whitespace()
                .map(str::to_owned)
                .collect();
            let (libs, cflags) = flags
                .into_iter()
                .partition(|f| f.starts_with("-l") || f.starts_with("-L"));
            return Ok((cflags, libs));
        }
    }
    let mut candidates = vec![PathBuf::from("/usr/lib/openigtlink/OpenIGTLinkConfig.cmake")];
    for root in [
        "/usr/lib/x86_64-linux-gnu/cmake",
        "/usr/lib/cmake",
        "/usr/local/lib/cmake",
        "/usr/local/lib",
    ] {
        if let Ok(entries) = std::fs::read_dir(root) {
            for e in entries.flatten() {
                if e.file_name().to_string_lossy().starts_with("OpenIGTLink") {
                    candidates.push(e.path().join("OpenIGTLinkConfig.cmake"));
                }
            }
        }
    }
    for config in candidates {
        let Ok(text) = std::fs::read_to_string(&config) else {
            continue;
        };
        let value = |key: &str| {
            text.lines()
                .find_map(|l| l.trim().strip_prefix(&format!("SET({key} ")))
                .map(|v| v.trim_end_matches(')').trim().trim_matches('"').to_owned())
        };
        if let (Some(include), Some(lib)) = (
            value("OpenIGTLink_INCLUDE_DIRS"),
            value("OpenIGTLink_LIBRARY_DIRS"),
        ) {
            return Ok((
                vec![format!("-I{include}")],
                vec![
                    format!("-L{lib}"),
                    format!("-Wl,-rpath,{lib}"),
                    "-lOpenIGTLink".into(),
                    "-lpthread".into(),
                ],
            ));
        }
    }
    Err(
        "the OpenIGTLink reference library was not found (no pkg-config entry, no OpenIGTLinkConfig.cmake): \
         run scripts/setup.sh (apt-get install libopenigtlink-dev)"
            .to_owned(),
    )
}

/// Builds `tests/peers/igtl_cpp_peer.cpp` against the reference library (once per test binary).
pub fn cpp_peer() -> PathBuf {
    static BUILT: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    BUILT
        .get_or_init(|| {
            let (cflags, libs) = openigtlink_flags()?;
            let out = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("igtl_cpp_peer_{}", std::process::id()));
            let source = peers_dir().join("igtl_cpp_peer.cpp");
            let result = Command::new("c++")
                .args(["-std=c++11", "-O1", "-w"])
                .args(&cflags)
                .arg(&source)
                .args(&libs)
                .arg("-o")
                .arg(&out)
                .output()
                .map_err(|e| format!("cannot run c++ ({e}): install build-essential (scripts/setup.sh)"))?;
            if !result.status.success() {
                return Err(format!(
                    "building the reference-library peer failed (is libopenigtlink-dev installed? scripts/setup.sh):\n{}",
                    String::from_utf8_lossy(&result.stderr)
                ));
            }
            Ok(out)
        })
        .clone()
        .unwrap_or_else(|e| panic!("{e}"))
}

/// A running peer process and the JSON lines it prints.
pub struct Peer {
    name: String,
    child: Child,
    lines: Receiver<Value>,
    stderr: Arc<Mutex<String>>,
}

impl Peer {
    /// Starts `program args`, collecting stdout lines (JSON) and stderr.
    pub fn spawn(name: &str, program: &Path, args: &[String]) -> Peer {
        let mut child = Command::new(program)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name} ({}): {e}", program.display()));
        let (tx, rx) = channel();
        let stdout = child.stdout.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if let Ok(v) = serde_json::from_str::<Value>(&line)
                    && tx.send(v).is_err()
                {
                    break;
                }
            }
        });
        let stderr = Arc::new(Mutex::new(String::new()));
        let mut err_pipe = child.stderr.take().unwrap();
        let sink = Arc::clone(&stderr);
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while let Ok(n) = err_pipe.read(&mut buf) {
                if n == 0 {
                    break;
                }
                sink.lock().unwrap().push_str(&String::from_utf8_lossy(&buf[..n]));
            }
        });
        Peer {
            name: name.to_owned(),
            child,
            lines: rx,
            stderr,
        }
    }

    /// The pyigtl peer in `mode` on `port`, with extra arguments.
    pub fn pyigtl(mode: &str, port: u16, extra: &[&str]) -> Peer {
        let mut args = vec![
            peers_dir().join("igtl_pyigtl_peer.py").display().to_string(),
            mode.to_owned(),
            port.to_string(),
        ];
        args.extend(extra.iter().map(|s| (*s).to_owned()));
        Peer::spawn(&format!("pyigtl {mode}"), Path::new(&python()), &args)
    }

    /// A Python script from the peers folder.
    pub fn python_script(script: &str, args: &[String]) -> Peer {
        let mut all = vec![peers_dir().join(script).display().to_string()];
        all.extend(args.iter().cloned());
        Peer::spawn(script, Path::new(&python()), &all)
    }

    /// The reference-library peer in `mode` on `port`.
    pub fn cpp(mode: &str, port: u16, extra: &[&str]) -> Peer {
        let mut args = vec![mode.to_owned(), port.to_string()];
        args.extend(extra.iter().map(|s| (*s).to_owned()));
        Peer::spawn(&format!("reference-library {mode}"), &cpp_peer(), &args)
    }

    /// The next JSON line, or a panic with the peer's stderr.
    pub fn next(&self) -> Value {
        match self.lines.recv_timeout(PEER_TIMEOUT) {
            Ok(v) => v,
            Err(RecvTimeoutError::Timeout) => panic!(
                "{}: no output within {PEER_TIMEOUT:?}; stderr:\n{}",
                self.name,
                self.stderr()
            ),
            Err(RecvTimeoutError::Disconnected) => {
                panic!("{}: exited; stderr:\n{}", self.name, self.stderr())
            }
        }
    }

    /// The next line whose "event" is `event` (earlier lines are discarded).
    pub fn wait_for(&self, event: &str) -> Value {
        let deadline = Instant::now() + PEER_TIMEOUT;
        while Instant::now() < deadline {
            let v = self.next();
            if v["event"] == event {
                return v;
            }
        }
        panic!("{}: no {event:?} line; stderr:\n{}", self.name, self.stderr());
    }

    /// What the peer wrote on stderr so far.
    pub fn stderr(&self) -> String {
        self.stderr.lock().unwrap().clone()
    }

    /// Waits for the process to end (up to the peer timeout); kills it otherwise.
    pub fn finish(mut self) {
        let deadline = Instant::now() + PEER_TIMEOUT;
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
        }
        let _ = self.child.wait();
    }
}

/// A JSON array of numbers as f64s.
pub fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// A JSON 4x4 (rows) as a nalgebra matrix.
pub fn matrix4(v: &Value) -> nalgebra::Matrix4<f64> {
    let rows: Vec<Vec<f64>> = v.as_array().unwrap().iter().map(f64s).collect();
    nalgebra::Matrix4::from_fn(|r, c| rows[r][c])
}

/// Largest absolute element difference.
pub fn max_abs_diff(a: &nalgebra::Matrix4<f64>, b: &nalgebra::Matrix4<f64>) -> f64 {
    (a - b).abs().max()
}
