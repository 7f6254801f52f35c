//! The CLI on a closed pipe: `cns-edit info FILE | head -0` must end the way `cat` does (by
//! SIGPIPE, with nothing on stderr), not with Rust's "failed printing to stdout" panic and
//! status 101. The pipe's read end is closed before the command starts, so its first write
//! fails every time.

use std::process::{Command, Stdio};

#[test]
fn a_closed_stdout_ends_the_cli_quietly() {
    let dir = tempfile::tempdir().expect("temp dir");
    let obj = dir.path().join("tri.obj");
    std::fs::write(&obj, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").expect("writes the OBJ");
    let (reader, writer) = std::io::pipe().expect("a pipe");
    drop(reader);
    let out = Command::new(env!("CARGO_BIN_EXE_cns-edit"))
        .arg("info")
        .arg(&obj)
        .stdout(writer)
        .stderr(Stdio::piped())
        .output()
        .expect("runs cns-edit");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_ne!(out.status.code(), Some(101), "{stderr}");
    #[cfg(unix)]
    {
        use std::os::unix::process::ExitStatusExt;
        assert_eq!(
            out.status.signal(),
            Some(13),
            "ended by SIGPIPE: {:?}",
            out.status
        );
    }
}
