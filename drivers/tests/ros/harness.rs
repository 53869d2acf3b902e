//! Test harness of the ROS peer tests: a real ROS 1 master (`roscore` on a free loopback port) and rospy
//! stand-ins driven over stdin/stdout. Every process is started in its own process group and torn down
//! by `Drop` (SIGINT, then SIGKILL after a grace period), so nothing is left running when a test fails.
//!
//! All ROS traffic stays on 127.0.0.1: children get `ROS_IP=127.0.0.1`, and so does this test process
//! ([`loopback_ros_ip`]). Set `MARUS_ROS_PYTHON` to use another interpreter than `/usr/bin/python3`
//! (which has Debian's rospy).

#![allow(dead_code)]

use std::io::{BufRead, BufReader, Write};
use std::net::TcpStream;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::Once;
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::time::{Duration, Instant};

/// Makes roslibrust (which reads `ROS_IP`) advertise this process on the loopback address.
pub fn loopback_ros_ip() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        #[allow(unsafe_code)]
        // SAFETY: set once, before any node of this test binary exists; every test calls this first and
        // waits on the `Once`, and nothing else in the binary touches the environment concurrently.
        unsafe {
            std::env::set_var("ROS_IP", "127.0.0.1");
        }
    });
}

/// The folder of the stand-in scripts.
pub fn scripts_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests").join("ros")
}

fn python() -> String {
    std::env::var("MARUS_ROS_PYTHON").unwrap_or_else(|_| "/usr/bin/python3".to_string())
}

fn signal_group(pgid: u32, signal: &str) {
    // The group was created for this child (process_group(0)), so -pgid names only its processes.
    let _ = Command::new("kill")
        .args(["-s", signal, "--", &format!("-{pgid}")])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status();
}

/// Stops a child's whole process group: SIGINT (roslaunch shuts its children down on it), SIGKILL after
/// `grace`.
fn stop_group(child: &mut Child, grace: Duration) {
    let pgid = child.id();
    if matches!(child.try_wait(), Ok(None)) {
        signal_group(pgid, "INT");
        let deadline = Instant::now() + grace;
        while Instant::now() < deadline {
            if matches!(child.try_wait(), Ok(Some(_))) {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    // Also reaps any grandchildren left in the group (rosmaster, rosout under roscore).
    signal_group(pgid, "KILL");
    let _ = child.wait();
}

/// A ROS master started for one test.
pub struct RosMaster {
    child: Child,
    /// `http://127.0.0.1:PORT`.
    pub uri: String,
    home: tempfile::TempDir,
}

impl RosMaster {
    /// Starts `roscore` on a free port and waits until it accepts connections.
    pub fn start() -> Self {
        loopback_ros_ip();
        let home = tempfile::tempdir().expect("a temp dir for ROS_HOME");
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .expect("a free port")
            .port();
        let uri = format!("http://127.0.0.1:{port}");
        let child = Command::new("roscore")
            .args(["-p", &port.to_string()])
            .env("ROS_MASTER_URI", &uri)
            .env("ROS_IP", "127.0.0.1")
            .env("ROS_HOME", home.path())
            .env("ROS_LOG_DIR", home.path().join("log"))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .process_group(0)
            .spawn()
            .expect("roscore runs (Debian package ros-core)");
        let master = Self { child, uri, home };
        let deadline = Instant::now() + Duration::from_secs(30);
        while TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(
                Instant::now() < deadline,
                "roscore did not listen on port {port} within 30 s"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        master
    }

    /// Environment for a ROS process of this master.
    pub fn env(&self) -> Vec<(String, String)> {
        vec![
            ("ROS_MASTER_URI".into(), self.uri.clone()),
            ("ROS_IP".into(), "127.0.0.1".into()),
            ("ROS_HOME".into(), self.home.path().display().to_string()),
            (
                "ROS_LOG_DIR".into(),
                self.home.path().join("log").display().to_string(),
            ),
            ("PYTHONUNBUFFERED".into(), "1".into()),
        ]
    }

    /// A scratch folder that lives as long as the master.
    pub fn scratch(&self) -> &Path {
        self.home.path()
    }
}

impl Drop for RosMaster {
    fn drop(&mut self) {
        stop_group(&mut self.child, Duration::from_secs(5));
    }
}

/// A rospy stand-in process, commanded line by line.
pub struct StandIn {
    child: Child,
    stdin: Option<ChildStdin>,
    lines: Receiver<String>,
    name: String,
}

impl StandIn {
    /// Runs `tests/ros/<script>` with `args` against `master` and waits for its `READY` line.
    pub fn spawn(master: &RosMaster, script: &str, args: &[String]) -> Self {
        let mut command = Command::new(python());
        command
            .arg(scripts_dir().join(script))
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .process_group(0);
        for (k, v) in master.env() {
            command.env(k, v);
        }
        let mut child = command
            .spawn()
            .expect("the stand-in starts (/usr/bin/python3 with rospy)");
        let stdout = child.stdout.take().expect("piped stdout");
        let stdin = child.stdin.take();
        let (tx, lines) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let mut standin = Self {
            child,
            stdin,
            lines,
            name: script.to_string(),
        };
        standin.expect_line("READY", Duration::from_secs(60));
        standin
    }

    /// Sends one command line.
    pub fn send(&mut self, command: &str) {
        let stdin = self.stdin.as_mut().expect("stdin open");
        writeln!(stdin, "{command}").expect("the stand-in reads its stdin");
        stdin.flush().expect("flush");
    }

    /// Waits for a line starting with `prefix`; returns the rest of it.
    pub fn expect_line(&mut self, prefix: &str, timeout: Duration) -> String {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    if let Some(rest) = line.strip_prefix(prefix) {
                        return rest.trim().to_string();
                    }
                }
                Err(RecvTimeoutError::Timeout) => {
                    panic!("{}: no {prefix:?} line within {timeout:?}", self.name)
                }
                Err(RecvTimeoutError::Disconnected) => {
                    panic!("{}: exited before printing {prefix:?}", self.name)
                }
            }
        }
    }

    /// Kills the stand-in with SIGKILL, as a crash would: it unregisters nothing from the master.
    pub fn crash(mut self) {
        self.stdin.take();
        signal_group(self.child.id(), "KILL");
        let _ = self.child.wait();
    }

    /// The stand-in's record (`dump`), as JSON.
    pub fn dump(&mut self) -> serde_json::Value {
        self.send("dump");
        let json = self.expect_line("DUMP ", Duration::from_secs(10));
        serde_json::from_str(&json).expect("the stand-in prints valid JSON")
    }
}

impl Drop for StandIn {
    fn drop(&mut self) {
        if let Some(mut stdin) = self.stdin.take() {
            let _ = writeln!(stdin, "quit");
        }
        let deadline = Instant::now() + Duration::from_secs(3);
        while Instant::now() < deadline {
            if matches!(self.child.try_wait(), Ok(Some(_))) {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        stop_group(&mut self.child, Duration::from_secs(2));
    }
}

/// Polls `condition` every millisecond until it returns `Some`, or panics with `what` after `timeout`.
pub fn wait_for<T>(what: &str, timeout: Duration, mut condition: impl FnMut() -> Option<T>) -> T {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(v) = condition() {
            return v;
        }
        assert!(
            Instant::now() < deadline,
            "timed out after {timeout:?} waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// Seconds since the UNIX epoch (the stand-ins record wall-clock times).
pub fn wall_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .expect("after 1970")
        .as_secs_f64()
}
