//! What `laser serve` gives and refuses a client that misbehaves: idle
//! connections that never log in, a flood that exhausts its file
//! descriptors, a storm of window changes on a closed window, races for
//! the last dashboards, too many channels, requests it does not serve;
//! the files it refuses to start with, the twin it keeps off the network,
//! the names it gives and what it logs.

use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::task::{Context, Poll, Waker};
use std::time::Duration;

use russh::ChannelMsg;
use russh::keys::PrivateKey;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, ReadBuf};
use tokio::net::TcpStream;
use tui::serve::client;

use super::{Launch, Server, Viewer, key, line};

/// A logged-in connection.
type Handle = russh::client::Handle<client::TrustAny>;
use crate::bus::TIMEOUT;
use crate::support::scratch;

/// A TCP connection to `to` from the loopback address `from` (any of
/// 127.0.0.0/8: each is another client address to the server).
async fn tcp_from(from: &str, to: SocketAddr) -> TcpStream {
    let socket = tokio::net::TcpSocket::new_v4().expect("a socket");
    socket
        .bind(format!("{from}:0").parse().expect("address"))
        .expect("bind a loopback address");
    socket.connect(to).await.expect("connected")
}

/// The first line the server sends on an idle connection (its banner),
/// or `None` when it closes the connection without a word.
async fn banner(stream: &mut TcpStream) -> Option<String> {
    let mut got = Vec::new();
    let mut buf = [0u8; 256];
    loop {
        let n = tokio::time::timeout(TIMEOUT, stream.read(&mut buf))
            .await
            .expect("the server neither spoke nor closed")
            .unwrap_or(0);
        if n == 0 {
            return (!got.is_empty()).then(|| String::from_utf8_lossy(&got).into_owned());
        }
        got.extend_from_slice(&buf[..n]);
        if got.contains(&b'\n') {
            return Some(String::from_utf8_lossy(&got).into_owned());
        }
    }
}

/// Reads `stream` to its end: the server closed it (within the deadline).
async fn closed_by_server(stream: &mut TcpStream, what: &str) {
    let mut buf = [0u8; 4096];
    loop {
        match tokio::time::timeout(TIMEOUT * 2, stream.read(&mut buf)).await {
            Err(_) => panic!("{what} was never closed"),
            Ok(Ok(0) | Err(_)) => return,
            Ok(Ok(_)) => {}
        }
    }
}

/// Logs in from the loopback address `from` and opens a dashboard.
async fn viewer_from(from: &str, addr: SocketAddr, key: &PrivateKey, user: &str) -> Viewer {
    let stream = tcp_from(from, addr).await;
    let handle = client::login(
        stream,
        Arc::new(russh::client::Config::default()),
        key.clone(),
        user,
    )
    .await
    .expect("logged in");
    Viewer {
        client: client::shell(handle, 80, 24).await.expect("a dashboard"),
        screen: vt100::Parser::new(24, 80, 0),
        closed: false,
    }
}

/// Logs in without a dashboard.
async fn session(addr: SocketAddr, key: &PrivateKey, user: &str) -> Handle {
    let stream = TcpStream::connect(addr).await.expect("connected");
    client::login(
        stream,
        Arc::new(russh::client::Config::default()),
        key.clone(),
        user,
    )
    .await
    .expect("logged in")
}

/// The server's answer to the last request on `channel` that wanted one.
async fn reply(channel: &mut russh::Channel<russh::client::Msg>, what: &str) -> bool {
    loop {
        match tokio::time::timeout(TIMEOUT, channel.wait()).await {
            Err(_) => panic!("no answer to {what}"),
            Ok(Some(ChannelMsg::Success)) => return true,
            Ok(Some(ChannelMsg::Failure) | None) => return false,
            Ok(Some(_)) => {}
        }
    }
}

fn authorized(dir: &std::path::Path, lines: &str) -> std::path::PathBuf {
    let path = dir.join("authorized_keys");
    std::fs::write(&path, lines).expect("keys");
    path
}

#[tokio::test(flavor = "multi_thread")]
async fn idle_connections_beyond_the_caps_are_closed_and_people_still_log_in() {
    let dir = scratch("ssh-startups");
    let ann = key(&dir, "ann");
    let keys = authorized(&dir, &line(&ann, "Ann"));
    // A login grace long enough never to end during the test.
    let server = Server::launch(
        &dir,
        &keys,
        &Launch {
            extra: &[
                "--max-startups",
                "4",
                "--max-startups-per-ip",
                "2",
                "--login-grace-s",
                "600",
            ],
            ..Launch::default()
        },
    );
    // Two idle connections from one address are kept (each gets the
    // banner), once the server has seen its start's probe, which came
    // from there too, go.
    let deadline = tokio::time::Instant::now() + TIMEOUT;
    let mut held = loop {
        let mut two = Vec::new();
        for _ in 0..2 {
            let mut c = tcp_from("127.0.0.1", server.addr).await;
            if let Some(b) = banner(&mut c).await {
                assert!(b.starts_with("SSH-2.0-"), "{b:?}");
                two.push(c);
            }
        }
        if two.len() == 2 {
            break two;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "two idle connections from one address were never kept"
        );
        drop(two);
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    // The third is closed at once, without one.
    let mut third = tcp_from("127.0.0.1", server.addr).await;
    assert_eq!(
        banner(&mut third).await,
        None,
        "a third idle connection from one address"
    );
    // Someone at another address logs in meanwhile.
    let mut bob = viewer_from("127.0.0.2", server.addr, &ann, "lab").await;
    bob.until("a dashboard", |s, _| s.contains("twin gm6 running"))
        .await;
    // Logged in, Bob no longer counts: two more idle ones from a third
    // address fill the server's 4, and a fifth is closed at once.
    for _ in 0..2 {
        let mut c = tcp_from("127.0.0.3", server.addr).await;
        assert!(
            banner(&mut c).await.is_some(),
            "a connection within the caps"
        );
        held.push(c);
    }
    let mut fifth = tcp_from("127.0.0.4", server.addr).await;
    assert_eq!(banner(&mut fifth).await, None, "a fifth idle connection");
    // Gone, they count no more (once the server has seen them go): a
    // login from the first address works.
    drop(held);
    let deadline = tokio::time::Instant::now() + TIMEOUT;
    let c = loop {
        match client::connect(server.addr, ann.clone(), "lab", 80, 24).await {
            Ok(c) => break c,
            Err(e) => {
                assert!(tokio::time::Instant::now() < deadline, "no login: {e:#}");
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        }
    };
    let mut ann_view = Viewer {
        client: c,
        screen: vt100::Parser::new(24, 80, 0),
        closed: false,
    };
    ann_view
        .until("a dashboard", |s, _| s.contains("twin gm6 running"))
        .await;
    assert!(
        server.log().contains("not logged in yet"),
        "{}",
        server.log()
    );
}

#[tokio::test(flavor = "multi_thread")]
async fn a_connection_that_does_not_log_in_within_the_grace_time_is_closed() {
    let dir = scratch("ssh-grace");
    let ann = key(&dir, "ann");
    let keys = authorized(&dir, &line(&ann, "Ann"));
    let mut server = Server::launch(
        &dir,
        &keys,
        &Launch {
            extra: &["--login-grace-s", "5"],
            ..Launch::default()
        },
    );
    // Silent, and with a banner but no key exchange.
    let mut silent = TcpStream::connect(server.addr).await.expect("connect");
    let mut talker = TcpStream::connect(server.addr).await.expect("connect");
    tokio::io::AsyncWriteExt::write_all(&mut talker, b"SSH-2.0-idle\r\n")
        .await
        .expect("banner");
    closed_by_server(&mut silent, "a silent connection").await;
    closed_by_server(&mut talker, "a connection that never logs in").await;
    server
        .log_until("the grace time's end", |l| {
            l.contains("no login within 5 s")
        })
        .await;
    // A login takes less.
    let mut v = Viewer::login(server.addr, &ann, 80, 24).await;
    v.until("a dashboard", |s, _| s.contains("twin gm6 running"))
        .await;
}

#[tokio::test(flavor = "multi_thread")]
async fn the_server_survives_running_out_of_file_descriptors() {
    let dir = scratch("ssh-fds");
    let ann = key(&dir, "ann");
    let keys = authorized(&dir, &line(&ann, "Ann"));
    // About 25 descriptors are in use once it runs: a few dozen idle
    // connections exhaust the rest, within the default caps (from 30
    // addresses, 4 each).
    let mut server = Server::launch(
        &dir,
        &keys,
        &Launch {
            private: true,
            nofile: Some(48),
            ..Launch::default()
        },
    );
    let mut flood = Vec::new();
    for n in 0..120 {
        let from = format!("127.0.2.{}", 1 + n % 30);
        let socket = tokio::net::TcpSocket::new_v4().expect("socket");
        socket
            .bind(format!("{from}:0").parse().expect("address"))
            .expect("bind");
        // Past the server's backlog a connect may wait: not for long.
        if let Ok(Ok(c)) =
            tokio::time::timeout(Duration::from_secs(2), socket.connect(server.addr)).await
        {
            flood.push(c);
        }
    }
    let log = server
        .log_until("no descriptor left", |l| {
            l.contains("Too many open files") || l.contains("os error 24")
        })
        .await;
    assert!(server.running(), "the server stopped:\n{log}");
    drop(flood);
    let mut v = Viewer::login(server.addr, &ann, 80, 24).await;
    v.until("a dashboard after the flood", |s, _| {
        s.contains("twin gm6 running")
    })
    .await;
    assert!(server.running(), "the server stopped:\n{}", server.log());
}

/// The TCP ports process `pid` listens on, and how many UDP sockets it
/// holds (from /proc: its descriptors' socket inodes in the tables).
fn sockets_of(pid: u32) -> (Vec<u16>, usize) {
    let inodes: std::collections::HashSet<String> = std::fs::read_dir(format!("/proc/{pid}/fd"))
        .expect("its descriptors")
        .filter_map(|e| std::fs::read_link(e.ok()?.path()).ok())
        .filter_map(|l| {
            let l = l.to_string_lossy().into_owned();
            Some(l.strip_prefix("socket:[")?.strip_suffix(']')?.to_owned())
        })
        .collect();
    let rows = |table: &str| -> Vec<Vec<String>> {
        std::fs::read_to_string(format!("/proc/{pid}/net/{table}"))
            .unwrap_or_default()
            .lines()
            .skip(1)
            .map(|l| l.split_whitespace().map(str::to_owned).collect::<Vec<_>>())
            .filter(|f| f.len() > 9 && inodes.contains(&f[9]))
            .collect()
    };
    let mut listening = Vec::new();
    for table in ["tcp", "tcp6"] {
        for f in rows(table) {
            // State 0A: listening.
            if f[3] == "0A" {
                let port = f[1].rsplit(':').next().unwrap_or_default();
                listening.push(u16::from_str_radix(port, 16).expect("a port"));
            }
        }
    }
    let udp = rows("udp").len() + rows("udp6").len();
    (listening, udp)
}

#[tokio::test(flavor = "multi_thread")]
async fn the_private_embedded_twin_opens_no_port_but_ssh() {
    let dir = scratch("ssh-private");
    let ann = key(&dir, "ann");
    let keys = authorized(&dir, &line(&ann, "Ann"));
    let server = Server::launch(
        &dir,
        &keys,
        &Launch {
            private: true,
            ..Launch::default()
        },
    );
    // Up: its twin runs and a dashboard sees it.
    let mut v = Viewer::login(server.addr, &ann, 80, 24).await;
    v.until("the twin", |s, _| s.contains("twin gm6 running"))
        .await;
    let (listening, udp) = sockets_of(server.child.id());
    assert_eq!(
        listening,
        [server.addr.port()],
        "the only port is SSH's; the log:\n{}",
        server.log()
    );
    assert_eq!(udp, 0, "no UDP socket");
}

/// A stream whose reads can be held: a client that stops reading keeps
/// its SSH window closed while it goes on sending.
struct Holdable {
    inner: TcpStream,
    hold: Arc<Hold>,
}

#[derive(Default)]
struct Hold {
    on: AtomicBool,
    waker: std::sync::Mutex<Option<Waker>>,
}

impl Hold {
    fn release(&self) {
        self.on.store(false, Ordering::SeqCst);
        if let Some(w) = self.waker.lock().expect("waker").take() {
            w.wake();
        }
    }
}

impl AsyncRead for Holdable {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<std::io::Result<()>> {
        let this = self.get_mut();
        if this.hold.on.load(Ordering::SeqCst) {
            *this.hold.waker.lock().expect("waker") = Some(cx.waker().clone());
            if this.hold.on.load(Ordering::SeqCst) {
                return Poll::Pending;
            }
        }
        Pin::new(&mut this.inner).poll_read(cx, buf)
    }
}

impl AsyncWrite for Holdable {
    fn poll_write(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<std::io::Result<usize>> {
        Pin::new(&mut self.get_mut().inner).poll_write(cx, buf)
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.get_mut().inner).poll_flush(cx)
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.get_mut().inner).poll_shutdown(cx)
    }
}

/// A figure of /proc/PID/status, kB.
fn status_kb(pid: u32, field: &str) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .expect("status")
        .lines()
        .find_map(|l| {
            l.strip_prefix(field)?
                .trim()
                .strip_suffix("kB")?
                .trim()
                .parse()
                .ok()
        })
        .expect("the figure")
}

#[tokio::test(flavor = "multi_thread")]
async fn window_changes_on_a_closed_window_keep_the_servers_memory_bounded() {
    let dir = scratch("ssh-resize");
    let ann = key(&dir, "ann");
    let keys = authorized(&dir, &line(&ann, "Ann"));
    let server = Server::launch(&dir, &keys, &Launch::default());
    let hold = Arc::new(Hold::default());
    let stream = Holdable {
        inner: TcpStream::connect(server.addr).await.expect("connect"),
        hold: hold.clone(),
    };
    let config = russh::client::Config {
        window_size: 32 * 1024,
        ..russh::client::Config::default()
    };
    let handle = client::login(stream, Arc::new(config), ann.clone(), "lab")
        .await
        .expect("logged in");
    let channel = handle.channel_open_session().await.expect("a channel");
    channel
        .request_pty(false, "xterm-256color", 80, 24, 0, 0, &[])
        .await
        .expect("pty");
    let (mut read, write) = channel.split();
    write.request_shell(true).await.expect("shell");
    let mut screen = vt100::Parser::new(24, 80, 0);
    let deadline = tokio::time::Instant::now() + TIMEOUT * 2;
    while !screen.screen().contents().contains("twin gm6 running") {
        match tokio::time::timeout_at(deadline, read.wait()).await {
            Ok(Some(ChannelMsg::Data { data })) => screen.process(&data),
            Ok(Some(_)) => {}
            _ => panic!("no dashboard:\n{}", screen.screen().contents()),
        }
    }
    // From now on nothing is read: the server may send 32 KiB more, then
    // its window is closed; the dashboard's redraws and the first window
    // changes fill it.
    hold.on.store(true, Ordering::SeqCst);
    let pid = server.child.id();
    let before_kb = status_kb(pid, "VmRSS:");
    let drain = tokio::spawn(async move { while read.wait().await.is_some() {} });
    const CHANGES: u32 = 100_000;
    for i in 0..CHANGES {
        let (cols, rows) = if i % 2 == 0 { (120, 40) } else { (100, 30) };
        write.window_change(cols, rows, 0, 0).await.expect("sent");
    }
    // The server has read every change when it answers a request sent
    // after them (reading again, for the answer).
    hold.release();
    let _ = tokio::time::timeout(TIMEOUT, handle.tcpip_forward("127.0.0.1", 0))
        .await
        .expect("an answer to the last request");
    let peak_kb = status_kb(pid, "VmHWM:");
    let grown_mb = peak_kb.saturating_sub(before_kb) as f64 / 1024.0;
    // Queued frames cost hundreds of bytes a change: 100 000 of them
    // are tens of MB. Kept to the last size, they cost nothing.
    assert!(
        grown_mb < 16.0,
        "{CHANGES} window changes grew the server by {grown_mb:.1} MB (from {before_kb} kB)"
    );
    drain.abort();
}

#[tokio::test(flavor = "multi_thread")]
async fn the_cap_on_dashboards_holds_when_shells_are_asked_for_at_once() {
    let dir = scratch("ssh-cap");
    let ann = key(&dir, "ann");
    let keys = authorized(&dir, &line(&ann, "Ann"));
    let server = Server::launch(
        &dir,
        &keys,
        &Launch {
            extra: &["--max-dashboards", "3"],
            ..Launch::default()
        },
    );
    // 3 connections, 3 channels each with a pty: 9 shell requests at once
    // for 3 places.
    let mut handles = Vec::new();
    let mut channels = Vec::new();
    for _ in 0..3 {
        let h = session(server.addr, &ann, "lab").await;
        for _ in 0..3 {
            let c = h.channel_open_session().await.expect("a channel");
            c.request_pty(false, "xterm-256color", 80, 24, 0, 0, &[])
                .await
                .expect("pty");
            channels.push(c);
        }
        handles.push(h);
    }
    // Sent without waiting for the answers: they come in together.
    for c in &channels {
        c.request_shell(true).await.expect("sent");
    }
    let mut granted = 0;
    for c in &mut channels {
        granted += usize::from(reply(c, "a shell request").await);
    }
    assert_eq!(granted, 3, "dashboards granted for 3 places");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_connection_may_open_eight_channels_and_no_more() {
    let dir = scratch("ssh-channels");
    let ann = key(&dir, "ann");
    let keys = authorized(&dir, &line(&ann, "Ann"));
    let server = Server::launch(&dir, &keys, &Launch::default());
    let h = session(server.addr, &ann, "lab").await;
    let mut open = Vec::new();
    for _ in 0..8 {
        open.push(h.channel_open_session().await.expect("one of 8 channels"));
    }
    let ninth = h.channel_open_session().await;
    assert!(
        matches!(
            ninth,
            Err(russh::Error::ChannelOpenFailure(
                russh::ChannelOpenFailure::ResourceShortage
            ))
        ),
        "a ninth channel: {:?}",
        ninth.map(|c| c.id())
    );
    // One closed, one more may open (the server reads the close first).
    open.remove(0).close().await.expect("closed");
    h.channel_open_session()
        .await
        .expect("a channel in place of a closed one");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_key_without_a_comment_is_named_by_its_fingerprint_not_by_the_client() {
    let dir = scratch("ssh-nocomment");
    let (ann, anon) = (key(&dir, "ann"), key(&dir, "anon"));
    let bare = anon.public_key().to_openssh().expect("openssh");
    let keys = authorized(&dir, &(line(&ann, "Ann") + &bare + "\n"));
    let server = Server::launch(&dir, &keys, &Launch::default());
    let mut a = Viewer::login(server.addr, &ann, 100, 24).await;
    a.until("the twin", |s, _| s.contains("twin gm6 running"))
        .await;
    // The key with no name logs in as "Ann (...)" and takes the lock.
    let handle = session(server.addr, &anon, "Ann (SHA256:annsfingerprint)").await;
    let mut x = Viewer {
        client: client::shell(handle, 100, 24).await.expect("a dashboard"),
        screen: vt100::Parser::new(24, 100, 0),
        closed: false,
    };
    x.until("the twin", |s, _| s.contains("twin gm6 running"))
        .await;
    x.keys(b"l").await;
    x.until("the lock", |s, _| s.contains("lock: you")).await;
    let fingerprint = anon
        .public_key()
        .fingerprint(russh::keys::HashAlg::Sha256)
        .to_string();
    let shown = format!("lock: key {}", &fingerprint[..14]);
    let screen = a.until("the holder", |s, _| s.contains("lock: ")).await;
    assert!(
        screen.contains(&shown) && !screen.contains("lock: Ann"),
        "{shown}?\n{screen}"
    );
}

#[tokio::test(flavor = "multi_thread")]
async fn requests_it_does_not_serve_fail_at_once() {
    let dir = scratch("ssh-requests");
    let ann = key(&dir, "ann");
    let keys = authorized(&dir, &line(&ann, "Ann"));
    let server = Server::launch(&dir, &keys, &Launch::default());
    let h = session(server.addr, &ann, "lab").await;
    let mut c = h.channel_open_session().await.expect("a channel");
    c.request_subsystem(true, "sftp").await.expect("sent");
    assert!(!reply(&mut c, "the sftp subsystem").await);
    c.set_env(true, "LANG", "C").await.expect("sent");
    assert!(!reply(&mut c, "an environment variable").await);
    c.request_x11(true, false, "MIT-MAGIC-COOKIE-1", "00", 0)
        .await
        .expect("sent");
    assert!(!reply(&mut c, "X11 forwarding").await);
    c.agent_forward(true).await.expect("sent");
    assert!(!reply(&mut c, "agent forwarding").await);
    c.exec(true, "id").await.expect("sent");
    assert!(!reply(&mut c, "a command").await);
    // And a dashboard still opens on the same channel.
    c.request_pty(false, "xterm-256color", 80, 24, 0, 0, &[])
        .await
        .expect("pty");
    c.request_shell(true).await.expect("sent");
    assert!(reply(&mut c, "a shell").await);

    // OpenSSH's sftp and scp are told no, rather than left waiting.
    if super::which("ssh").is_err() {
        eprintln!("no OpenSSH client here: skipped");
        return;
    }
    let port = server.addr.port().to_string();
    let key_path = dir.join("ann");
    let common = [
        "-o",
        "StrictHostKeyChecking=no",
        "-o",
        "UserKnownHostsFile=/dev/null",
        "-o",
        "BatchMode=yes",
        "-i",
        key_path.to_str().expect("path"),
    ];
    let mut ssh = std::process::Command::new("ssh");
    ssh.args(["-p", &port])
        .args(common)
        .args(["-s", "ann@127.0.0.1", "sftp"]);
    let out = crate::support::output_within(&mut ssh, "ssh -s sftp", TIMEOUT);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("subsystem request failed"), "{err}");
    let target = dir.join("copied");
    let mut scp = std::process::Command::new("scp");
    scp.args(["-P", &port])
        .args(common)
        .arg("ann@127.0.0.1:/etc/hostname")
        .arg(&target);
    let out = crate::support::output_within(&mut scp, "scp", TIMEOUT);
    assert!(!out.status.success());
    assert!(!target.exists());
}

#[test]
fn loose_permissions_and_a_dangling_host_key_link_refuse_to_start() {
    use std::os::unix::fs::PermissionsExt;
    let dir = scratch("ssh-modes");
    let ann = key(&dir, "ann");
    let keys_dir = dir.join("keys");
    std::fs::create_dir(&keys_dir).expect("dir");
    let keys = keys_dir.join("authorized_keys");
    std::fs::write(&keys, line(&ann, "Ann")).expect("keys");
    let host_key = dir.join("host_key");
    let start = |host_key: &std::path::Path| {
        let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_laser"));
        cmd.args(["serve", "--ssh", "127.0.0.1:0", "--duration", "3"])
            .arg("--authorized-keys")
            .arg(&keys)
            .arg("--host-key")
            .arg(host_key);
        let out = crate::support::output_within(&mut cmd, "laser serve", TIMEOUT);
        (
            out.status.success(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let chmod = |path: &std::path::Path, mode: u32| {
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode)).expect("chmod");
    };
    // As they should be: it starts (and makes its host key, 0600).
    chmod(&keys, 0o644);
    let (ok, err) = start(&host_key);
    assert!(ok, "{err}");
    let mode = std::fs::metadata(&host_key)
        .expect("made")
        .permissions()
        .mode();
    assert_eq!(mode & 0o777, 0o600);

    // A host key others may read.
    chmod(&host_key, 0o640);
    let (ok, err) = start(&host_key);
    assert!(!ok, "started with a group-readable host key");
    assert!(err.contains("0640") && err.contains("chmod 600"), "{err}");
    chmod(&host_key, 0o600);

    // An authorized-keys file, or its directory, others may write.
    chmod(&keys, 0o666);
    let (ok, err) = start(&host_key);
    assert!(!ok, "started with a world-writable authorized-keys file");
    assert!(err.contains("0666") && err.contains("writable"), "{err}");
    chmod(&keys, 0o644);
    chmod(&keys_dir, 0o777);
    let (ok, err) = start(&host_key);
    assert!(
        !ok,
        "started with a world-writable authorized-keys directory"
    );
    assert!(err.contains("0777") && err.contains("directory"), "{err}");
    chmod(&keys_dir, 0o755);

    // A dangling symbolic link where the host key goes is not followed.
    let planted = dir.join("planted");
    let link = dir.join("host_key_link");
    std::os::unix::fs::symlink(&planted, &link).expect("symlink");
    let (ok, err) = start(&link);
    assert!(!ok, "made a host key through a dangling link");
    assert!(err.contains("symbolic link"), "{err}");
    assert!(!planted.exists(), "a key was written at the link's target");
}

#[tokio::test(flavor = "multi_thread")]
async fn the_log_says_who_came_what_was_refused_and_when_they_left() {
    let dir = scratch("ssh-logging");
    let (ann, opt) = (key(&dir, "ann"), key(&dir, "opt"));
    let with_options = format!("no-pty {}", line(&opt, "Opt").trim_end());
    let keys = authorized(&dir, &(line(&ann, "Ann") + &with_options + "\n"));
    let mut server = Server::launch(&dir, &keys, &Launch::default());
    // A key refused for its line's options: its fingerprint and address.
    assert!(session_or_refusal(server.addr, &opt).await.is_err());
    let opt_fp = opt
        .public_key()
        .fingerprint(russh::keys::HashAlg::Sha256)
        .to_string();
    server
        .log_until("the refused key", |l| {
            l.lines()
                .any(|l| l.contains(&opt_fp) && l.contains("127.0.0.1:") && l.contains("options"))
        })
        .await;
    // Ann: a dashboard, a command, a subsystem, a port forwarding.
    let mut a = Viewer::login(server.addr, &ann, 80, 24).await;
    a.until("the twin", |s, _| s.contains("twin gm6 running"))
        .await;
    let mut c = a
        .client
        .handle
        .channel_open_session()
        .await
        .expect("channel");
    c.exec(true, "id").await.expect("sent");
    assert!(!reply(&mut c, "a command").await);
    c.request_subsystem(true, "sftp").await.expect("sent");
    assert!(!reply(&mut c, "sftp").await);
    assert!(
        a.client
            .handle
            .channel_open_direct_tcpip("127.0.0.1", 22, "127.0.0.1", 5000)
            .await
            .is_err()
    );
    server
        .log_until("the refusals", |l| {
            l.contains("refused Ann's command")
                && l.contains("refused Ann's subsystem \"sftp\"")
                && l.contains("refused Ann's forwarding to 127.0.0.1:22")
        })
        .await;
    a.until("the twin", |s, _| s.contains("twin gm6 running"))
        .await;
    // Quitting ends the dashboard; leaving ends the session.
    a.keys(b"q").await;
    a.until("the end", |_, closed| closed).await;
    server
        .log_until("the dashboard's end", |l| {
            l.contains("Ann's dashboard closed")
        })
        .await;
    a.client
        .handle
        .disconnect(russh::Disconnect::ByApplication, "", "")
        .await
        .expect("disconnected");
    let log = server
        .log_until("Ann's leaving", |l| l.contains("Ann left after"))
        .await;
    let left = log
        .lines()
        .find(|l| l.contains("Ann left after"))
        .unwrap_or_default();
    assert!(left.contains("1 dashboard"), "{left}");
    // A client that goes mid-frame is no error.
    let mut b = Viewer::login(server.addr, &ann, 200, 60).await;
    b.until("the twin", |s, _| s.contains("twin gm6 running"))
        .await;
    drop(b);
    let log = server
        .log_until("the second leaving", |l| {
            l.matches("Ann left after").count() == 2
        })
        .await;
    for noise in [
        "ended on an error",
        "Broken pipe",
        "Failed to show the cursor",
    ] {
        assert!(!log.contains(noise), "{noise}:\n{log}");
    }
}

/// Logs in with `key`: the connection, or the refusal.
async fn session_or_refusal(addr: SocketAddr, key: &PrivateKey) -> anyhow::Result<Handle> {
    let stream = TcpStream::connect(addr).await?;
    client::login(
        stream,
        Arc::new(russh::client::Config::default()),
        key.clone(),
        "lab",
    )
    .await
}
