//! The inputs: each reads its transport and hands raw data to the hub
//! without decoding it (the hub decodes after the rate limit). The queue
//! to the hub is bounded by count and by bytes; what does not fit is
//! dropped at once and counted for its source (`queue_full`), so that a
//! hub that falls behind never blocks an input or grows memory.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::time::Duration;

use anyhow::Result;
use laser_bus::Keys;
use laser_kit::connect::zerr;
use tokio::sync::mpsc;
use twin::Axis;

use super::config::UdpFormat;
use crate::Sample;
use crate::decode::DecodeError;

/// Inputs queued for the hub, at most.
pub(super) const QUEUE: usize = 1 << 16;

/// Bytes queued for the hub, at most (datagrams and payloads, plus
/// [`OVERHEAD`] each).
pub(super) const QUEUE_BYTES: usize = 16 << 20;

/// What one queued input costs besides its bytes, bytes.
const OVERHEAD: usize = 64;

/// Marks samples this bridge republished, so that its own Zenoh input
/// does not take them again.
pub(super) const BRIDGED: &[u8] = b"laser-bridge";

/// Which hardware key a bus payload came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum BusKey {
    /// `hw/amp/<axis>`.
    Amp(Axis),
    /// `hw/camera`.
    Camera,
}

/// What an input hands the hub.
pub(super) enum Raw {
    /// A JSON-line datagram.
    Json(Vec<u8>),
    /// A packed f64 frame.
    Binary(Vec<u8>),
    /// A payload from a hardware key on the bus.
    Bus(BusKey, Vec<u8>),
    /// Already decoded (CSV rows).
    Decoded(Result<Vec<Sample>, DecodeError>),
    /// A CSV trace started again from its top.
    Restart,
}

/// Raw data from source number `source`.
pub(super) struct Input {
    /// Index of the source.
    pub source: usize,
    /// What came in.
    pub raw: Raw,
}

impl Input {
    /// What it costs in the queue, bytes.
    fn cost(&self) -> usize {
        OVERHEAD
            + match &self.raw {
                Raw::Json(b) | Raw::Binary(b) | Raw::Bus(_, b) => b.len(),
                Raw::Decoded(Ok(s)) => s.len() * std::mem::size_of::<Sample>(),
                Raw::Decoded(Err(_)) | Raw::Restart => 0,
            }
    }
}

/// Inputs dropped per source because the queue was full, not yet counted
/// by the hub.
pub(super) type Drops = Arc<[AtomicU64]>;

/// The inputs' end of the queue to the hub.
#[derive(Clone)]
pub(super) struct Queue {
    tx: mpsc::Sender<Input>,
    bytes: Arc<AtomicUsize>,
    drops: Drops,
}

/// The hub's end of the queue.
pub(super) struct Inbox {
    rx: mpsc::Receiver<Input>,
    bytes: Arc<AtomicUsize>,
    /// What the inputs dropped.
    pub drops: Drops,
}

/// A queue for `sources` inputs.
pub(super) fn queue(sources: usize) -> (Queue, Inbox) {
    let (tx, rx) = mpsc::channel(QUEUE);
    let bytes = Arc::new(AtomicUsize::new(0));
    let drops: Drops = (0..sources).map(|_| AtomicU64::new(0)).collect();
    (
        Queue {
            tx,
            bytes: bytes.clone(),
            drops: drops.clone(),
        },
        Inbox { rx, bytes, drops },
    )
}

impl Queue {
    /// Hands `input` to the hub without waiting, or drops and counts it
    /// when the queue is full (by count or by bytes). False when the hub
    /// is gone.
    pub(super) fn offer(&self, input: Input) -> bool {
        let (id, cost) = (input.source, input.cost());
        let drop = |drops: &Drops| {
            if let Some(d) = drops.get(id) {
                d.fetch_add(1, Ordering::Relaxed);
            }
        };
        if self.bytes.fetch_add(cost, Ordering::Relaxed) + cost > QUEUE_BYTES {
            self.bytes.fetch_sub(cost, Ordering::Relaxed);
            drop(&self.drops);
            return true;
        }
        match self.tx.try_send(input) {
            Ok(()) => true,
            Err(e) => {
                self.bytes.fetch_sub(cost, Ordering::Relaxed);
                match e {
                    mpsc::error::TrySendError::Full(_) => {
                        drop(&self.drops);
                        true
                    }
                    mpsc::error::TrySendError::Closed(_) => false,
                }
            }
        }
    }

    /// Hands `input` to the hub, waiting for room (a file, which can
    /// wait). False when the hub is gone.
    pub(super) async fn send(&self, input: Input) -> bool {
        let cost = input.cost();
        self.bytes.fetch_add(cost, Ordering::Relaxed);
        if self.tx.send(input).await.is_err() {
            self.bytes.fetch_sub(cost, Ordering::Relaxed);
            return false;
        }
        true
    }
}

impl Inbox {
    /// The next input, or `None` when every input has stopped.
    pub(super) async fn recv(&mut self) -> Option<Input> {
        let input = self.rx.recv().await?;
        self.bytes.fetch_sub(input.cost(), Ordering::Relaxed);
        Some(input)
    }
}

/// A UDP socket with a receive buffer large enough for bursts (4 MiB, or
/// what the system allows).
pub(super) fn udp_socket(addr: SocketAddr) -> Result<tokio::net::UdpSocket> {
    let domain = if addr.is_ipv4() {
        socket2::Domain::IPV4
    } else {
        socket2::Domain::IPV6
    };
    let s = socket2::Socket::new(domain, socket2::Type::DGRAM, Some(socket2::Protocol::UDP))?;
    let _ = s.set_recv_buffer_size(4 << 20);
    s.set_nonblocking(true)?;
    s.bind(&addr.into())?;
    Ok(tokio::net::UdpSocket::from_std(s.into())?)
}

/// Reads datagrams from `socket` until the hub is gone.
pub(super) fn spawn_udp(
    socket: tokio::net::UdpSocket,
    addr: SocketAddr,
    format: UdpFormat,
    id: usize,
    queue: Queue,
) {
    tokio::spawn(async move {
        let mut buf = vec![0u8; 65_536];
        loop {
            let n = match socket.recv_from(&mut buf).await {
                Ok((n, _)) => n,
                // An ICMP error from an earlier send, or an interrupted
                // call: the socket goes on.
                Err(e) if e.kind() != std::io::ErrorKind::NotConnected => {
                    tracing::warn!(%addr, error = %e, "cannot read the socket");
                    continue;
                }
                Err(_) => break,
            };
            let bytes = buf[..n].to_vec();
            let raw = match format {
                UdpFormat::Json => Raw::Json(bytes),
                UdpFormat::Binary => Raw::Binary(bytes),
            };
            // Never waits: a datagram that does not fit is counted, not
            // left to the kernel to drop unseen.
            if !queue.offer(Input { source: id, raw }) {
                break;
            }
        }
    });
}

/// How long after the first row a row of time `t_s` is due, or `None`
/// when it cannot be (a time before the first, or too far away for a
/// timer): such rows go at once, in file order.
fn due_after(t0_s: f64, t_s: f64) -> Option<Duration> {
    Duration::try_from_secs_f64(t_s - t0_s).ok()
}

/// Feeds a CSV trace's rows, by their time or as fast as the hub takes
/// them.
pub(super) fn spawn_csv(
    rows: Vec<Result<Vec<Sample>, DecodeError>>,
    realtime: bool,
    id: usize,
    queue: Queue,
) {
    tokio::spawn(async move {
        let restart = Input {
            source: id,
            raw: Raw::Restart,
        };
        if !queue.send(restart).await {
            return;
        }
        let t0 = rows
            .iter()
            .find_map(|r| r.as_ref().ok().and_then(|s| s.first().map(Sample::t_s)));
        let begun = tokio::time::Instant::now();
        for row in rows {
            if realtime
                && let (Some(t0), Ok(s)) = (t0, &row)
                && let Some(after) = s.first().and_then(|s| due_after(t0, s.t_s()))
                && let Some(at) = begun.checked_add(after)
            {
                tokio::time::sleep_until(at).await;
            }
            let input = Input {
                source: id,
                raw: Raw::Decoded(row),
            };
            if !queue.send(input).await {
                break;
            }
        }
    });
}

/// Subscribers that take the hardware telemetry published on the bus
/// (but not what this bridge republishes itself).
pub(super) async fn zenoh(
    session: &zenoh::Session,
    keys: &Keys,
    id: usize,
    queue: &Queue,
) -> Result<Vec<zenoh::pubsub::Subscriber<()>>> {
    let mut subs = Vec::new();
    for axis in Axis::ALL {
        subs.push(hw_input(session, keys.hw_amp(axis), BusKey::Amp(axis), id, queue).await?);
    }
    subs.push(hw_input(session, keys.hw_camera(), BusKey::Camera, id, queue).await?);
    Ok(subs)
}

/// A subscriber on one hardware key: payloads handed to the hub as they
/// are (it decodes them after the rate limit), without waiting, as source
/// `id`.
async fn hw_input(
    session: &zenoh::Session,
    key: String,
    kind: BusKey,
    id: usize,
    queue: &Queue,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    let queue = queue.clone();
    session
        .declare_subscriber(key)
        .callback(move |s| {
            if s.attachment()
                .is_some_and(|a| a.to_bytes().as_ref() == BRIDGED)
            {
                return;
            }
            let bytes = s.payload().to_bytes().into_owned();
            queue.offer(Input {
                source: id,
                raw: Raw::Bus(kind, bytes),
            });
        })
        .await
        .map_err(|e| zerr(&e))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn datagram(n: usize) -> Input {
        Input {
            source: 1,
            raw: Raw::Json(vec![b' '; n]),
        }
    }

    #[test]
    fn a_full_queue_drops_and_counts_by_bytes_and_by_count() {
        let (q, mut inbox) = queue(2);
        // 64 KiB datagrams: the byte budget, not the count, is the bound.
        let big = 65_000;
        let fit = QUEUE_BYTES / (big + OVERHEAD);
        for _ in 0..fit + 10 {
            assert!(q.offer(datagram(big)));
        }
        assert_eq!(inbox.drops[1].load(Ordering::Relaxed), 10);
        assert_eq!(inbox.drops[0].load(Ordering::Relaxed), 0);
        assert!(inbox.bytes.load(Ordering::Relaxed) <= QUEUE_BYTES);
        // Taking one makes room for one.
        let rt = tokio::runtime::Builder::new_current_thread()
            .build()
            .expect("runtime");
        assert!(rt.block_on(inbox.recv()).is_some());
        assert!(q.offer(datagram(big)));
        assert_eq!(inbox.drops[1].load(Ordering::Relaxed), 10);
        // Small ones: the count is the bound.
        let (q, inbox) = queue(2);
        for _ in 0..QUEUE + 5 {
            q.offer(datagram(10));
        }
        assert_eq!(inbox.drops[1].load(Ordering::Relaxed), 5);
    }

    #[test]
    fn rows_far_in_the_future_or_past_are_not_timer_panics() {
        assert_eq!(due_after(10.0, 10.5), Some(Duration::from_millis(500)));
        assert_eq!(due_after(0.0, 1e20), None);
        assert_eq!(due_after(5.0, 1.0), None);
        assert_eq!(due_after(0.0, f64::NAN), None);
    }
}
