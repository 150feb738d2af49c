//! One engine worker process: spawn, talk, and make sure it dies.
//!
//! The worker runs `worker/worker.py` (embedded in this crate) under the
//! venv's Python, as the leader of a new process group; the engine it starts
//! joins that group. Killing the group therefore kills the engine too, which
//! matters because an orphaned engine ignores SIGTERM and runs forever.
//! The worker also kills its group by itself when its stdin closes or its
//! parent disappears, so nothing survives a parent killed with SIGKILL.

use std::collections::VecDeque;
use std::io::{BufRead, BufReader, Read, Write};
use std::os::fd::AsRawFd;
use std::os::unix::process::CommandExt;
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::protocol::op;
use crate::{Error, Result};

/// The worker's Python source, shipped inside the binary.
const WORKER_PY: &str = include_str!("../worker/worker.py");

/// How many stderr lines of a worker are kept for error messages.
const STDERR_LINES: usize = 20;

/// A running worker process.
pub(crate) struct Worker {
    child: Child,
    stdin: ChildStdin,
    stdout: ChildStdout,
    stderr_tail: Arc<Mutex<VecDeque<String>>>,
    pid: u32,
    buf: Vec<u8>,
    closed: bool,
    work_dir: Option<std::path::PathBuf>,
}

impl Worker {
    /// Starts `python -c WORKER_PY` in a new process group.
    pub fn spawn(python: &std::path::Path, args: &[String]) -> Result<Self> {
        let mut cmd = Command::new(python);
        cmd.arg("-c").arg(WORKER_PY).args(args);
        cmd.stdin(Stdio::piped()).stdout(Stdio::piped()).stderr(Stdio::piped());
        cmd.process_group(0);
        // The engine writes `_vizdoom.ini` and `_vizdoom/` into its working
        // directory: keep them out of the user's, and give every worker its
        // own (engines starting together raced on one shared ini file).
        static NEXT: AtomicUsize = AtomicUsize::new(0);
        let cwd = std::env::temp_dir().join("slamdoom-engine").join(format!(
            "{}-{}",
            std::process::id(),
            NEXT.fetch_add(1, Ordering::Relaxed)
        ));
        let cwd = std::fs::create_dir_all(&cwd).is_ok().then(|| {
            cmd.current_dir(&cwd);
            cwd
        });
        let mut child = cmd.spawn().map_err(|source| Error::Spawn { python: python.display().to_string(), source })?;
        let work_dir = cwd;
        let pid = child.id();
        let (Some(stdin), Some(stdout), Some(stderr)) = (child.stdin.take(), child.stdout.take(), child.stderr.take())
        else {
            kill_group(pid, &mut child);
            return Err(Error::Crashed { pid, reason: "pipes missing".into(), stderr: String::new() });
        };
        // Bigger pipes: a 320x240 step is ~400 kB; the default 64 kB pipe
        // would take a dozen wake-ups per step.
        for fd in [stdin.as_raw_fd(), stdout.as_raw_fd()] {
            // SAFETY: fcntl on a descriptor we own; failure is harmless.
            unsafe { libc::fcntl(fd, libc::F_SETPIPE_SZ, 1 << 20) };
        }
        let stderr_tail = Arc::new(Mutex::new(VecDeque::new()));
        let tail = Arc::clone(&stderr_tail);
        std::thread::Builder::new()
            .name(format!("doom-stderr-{pid}"))
            .spawn(move || {
                for line in BufReader::new(stderr).lines().map_while(|l| l.ok()) {
                    tracing::trace!(target: "doom::engine", pid, "{line}");
                    if let Ok(mut t) = tail.lock() {
                        if t.len() == STDERR_LINES {
                            t.pop_front();
                        }
                        t.push_back(line);
                    }
                }
            })
            .map_err(|source| Error::Spawn { python: python.display().to_string(), source })?;
        Ok(Self { child, stdin, stdout, stderr_tail, pid, buf: Vec::new(), closed: false, work_dir })
    }

    /// The worker's process id (also its process group id).
    pub fn pid(&self) -> u32 {
        self.pid
    }

    /// The last lines of the worker's stderr, formatted for an error message.
    pub fn stderr_tail(&self) -> String {
        // Give the reader thread a moment to drain what a dying worker wrote.
        std::thread::sleep(Duration::from_millis(50));
        let lines: Vec<String> = self.stderr_tail.lock().map(|t| t.iter().cloned().collect()).unwrap_or_default();
        if lines.is_empty() { String::new() } else { format!("\n--- worker stderr ---\n{}", lines.join("\n")) }
    }

    fn crashed(&self, reason: impl Into<String>) -> Error {
        Error::Crashed { pid: self.pid, reason: reason.into(), stderr: self.stderr_tail() }
    }

    /// Sends one request without waiting for the reply.
    pub fn send(&mut self, opcode: u8, payload: &[u8]) -> Result<()> {
        if self.closed {
            return Err(self.crashed("worker already closed"));
        }
        let len = u32::try_from(payload.len() + 1).map_err(|_| Error::Config("request too large".into()))?;
        let mut msg = Vec::with_capacity(payload.len() + 5);
        msg.extend(len.to_le_bytes());
        msg.push(opcode);
        msg.extend(payload);
        self.stdin.write_all(&msg).and_then(|_| self.stdin.flush()).map_err(|e| self.crashed(format!("write: {e}")))
    }

    /// Waits for one reply (at most `timeout`) and returns its bytes.
    pub fn recv(&mut self, timeout: Duration) -> Result<&[u8]> {
        let deadline = Instant::now() + timeout;
        let mut len = [0u8; 4];
        self.read_exact_by(&mut len, deadline, timeout)?;
        let n = u32::from_le_bytes(len) as usize;
        let mut buf = std::mem::take(&mut self.buf);
        buf.resize(n, 0);
        let r = self.read_exact_by(&mut buf, deadline, timeout);
        self.buf = buf;
        r?;
        Ok(&self.buf)
    }

    fn read_exact_by(&mut self, out: &mut [u8], deadline: Instant, timeout: Duration) -> Result<()> {
        let fd = self.stdout.as_raw_fd();
        let mut got = 0;
        while got < out.len() {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(Error::Timeout { pid: self.pid, after: timeout });
            }
            let mut pfd = libc::pollfd { fd, events: libc::POLLIN, revents: 0 };
            let ms = left.as_millis().clamp(1, i32::MAX as u128) as i32;
            // SAFETY: one valid pollfd for the duration of the call.
            let rc = unsafe { libc::poll(&mut pfd, 1, ms) };
            if rc < 0 {
                let e = std::io::Error::last_os_error();
                if e.kind() == std::io::ErrorKind::Interrupted {
                    continue;
                }
                return Err(self.crashed(format!("poll: {e}")));
            }
            if rc == 0 {
                continue;
            }
            match self.stdout.read(&mut out[got..]) {
                Ok(0) => return Err(self.crashed("the worker closed its pipe (process died)")),
                Ok(n) => got += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(self.crashed(format!("read: {e}"))),
            }
        }
        Ok(())
    }

    /// Asks the worker to close the game, then kills the group whatever it
    /// answered. Idempotent.
    pub fn close(&mut self) {
        if self.closed {
            return;
        }
        if self.send(op::CLOSE, &[]).is_ok() {
            let _ = self.recv(Duration::from_secs(3));
            let deadline = Instant::now() + Duration::from_secs(2);
            while Instant::now() < deadline {
                if let Ok(Some(_)) = self.child.try_wait() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
        }
        self.closed = true;
        kill_group(self.pid, &mut self.child);
    }

    /// Kills the worker and its engine at once (no goodbye).
    pub fn kill(&mut self) {
        self.closed = true;
        kill_group(self.pid, &mut self.child);
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        self.close();
        if let Some(d) = self.work_dir.take() {
            let _ = std::fs::remove_dir_all(d);
        }
    }
}

/// SIGKILLs the process group `pgid` (worker + engine) and reaps the worker.
fn kill_group(pgid: u32, child: &mut Child) {
    if let Ok(pg) = i32::try_from(pgid) {
        // SAFETY: plain syscall; the group is ours (created by process_group(0)).
        unsafe { libc::kill(-pg, libc::SIGKILL) };
    }
    let _ = child.kill();
    let _ = child.wait();
}
