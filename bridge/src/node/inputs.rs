//! The inputs: each reads its transport and hands raw data to the core
//! without decoding it (the core decodes after the rate limit).

use std::net::SocketAddr;
use std::time::Duration;

use anyhow::Result;
use tokio::sync::mpsc;
use twin::Axis;
use twin::bus::Keys;
use twin::bus::connect::zerr;
use twin::bus::hw::{HwAmp, HwCamera};

use super::config::UdpFormat;
use crate::Sample;
use crate::decode::{self, DecodeError};

/// Inputs queued for the core, at most.
pub const QUEUE: usize = 1 << 16;

/// Marks samples this bridge republished, so that its own Zenoh input
/// does not take them again.
pub const BRIDGED: &[u8] = b"laser-bridge";

/// What an input hands the core.
pub enum Raw {
    /// A JSON-line datagram.
    Json(Vec<u8>),
    /// A packed f64 frame.
    Binary(Vec<u8>),
    /// Already decoded (CSV rows, bus payloads).
    Decoded(Result<Vec<Sample>, DecodeError>),
    /// A CSV trace started again from its top.
    Restart,
}

/// Raw data from source number `source`.
pub struct Input {
    /// Index of the source.
    pub source: usize,
    /// What came in.
    pub raw: Raw,
}

/// A UDP socket with a receive buffer large enough for bursts (4 MiB, or
/// what the system allows).
pub fn udp_socket(addr: SocketAddr) -> Result<tokio::net::UdpSocket> {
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

/// Reads datagrams from `socket` until the core is gone.
pub fn spawn_udp(
    socket: tokio::net::UdpSocket,
    addr: SocketAddr,
    format: UdpFormat,
    id: usize,
    tx: mpsc::Sender<Input>,
) {
    tokio::spawn(async move {
        let mut buf = vec![0u8; 65_536];
        loop {
            let n = match socket.recv_from(&mut buf).await {
                Ok((n, _)) => n,
                // An ICMP error from an earlier send, or an interrupted
                // call: the socket goes on.
                Err(e) if e.kind() != std::io::ErrorKind::NotConnected => {
                    eprintln!("laser bridge: {addr}: {e}");
                    continue;
                }
                Err(_) => break,
            };
            let bytes = buf[..n].to_vec();
            let raw = match format {
                UdpFormat::Json => Raw::Json(bytes),
                UdpFormat::Binary => Raw::Binary(bytes),
            };
            if tx.send(Input { source: id, raw }).await.is_err() {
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

/// Feeds a CSV trace's rows, by their time or as fast as the core takes
/// them.
pub fn spawn_csv(
    rows: Vec<Result<Vec<Sample>, DecodeError>>,
    realtime: bool,
    id: usize,
    tx: mpsc::Sender<Input>,
) {
    tokio::spawn(async move {
        let restart = Input {
            source: id,
            raw: Raw::Restart,
        };
        if tx.send(restart).await.is_err() {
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
            if tx.send(input).await.is_err() {
                break;
            }
        }
    });
}

/// Subscribers that take the hardware telemetry published on the bus
/// (but not what this bridge republishes itself).
pub async fn zenoh(
    session: &zenoh::Session,
    keys: &Keys,
    id: usize,
    tx: &mpsc::Sender<Input>,
) -> Result<Vec<zenoh::pubsub::Subscriber<()>>> {
    let mut subs = Vec::new();
    for axis in Axis::ALL {
        let amp = hw_input(session, keys.hw_amp(axis), id, tx, move |a: HwAmp| {
            Sample::Amp(axis, a)
        });
        subs.push(amp.await?);
    }
    let camera = hw_input(session, keys.hw_camera(), id, tx, |c: HwCamera| {
        Sample::Camera(c)
    });
    subs.push(camera.await?);
    Ok(subs)
}

/// A subscriber on one hardware key: payloads decoded as `T`, checked, and
/// handed to the core (without waiting) as source `id`.
async fn hw_input<T: serde::de::DeserializeOwned + 'static>(
    session: &zenoh::Session,
    key: String,
    id: usize,
    tx: &mpsc::Sender<Input>,
    wrap: impl Fn(T) -> Sample + Send + Sync + 'static,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    let tx = tx.clone();
    session
        .declare_subscriber(key)
        .callback(move |s| {
            if s.attachment()
                .is_some_and(|a| a.to_bytes().as_ref() == BRIDGED)
            {
                return;
            }
            let decoded = serde_json::from_slice::<T>(&s.payload().to_bytes())
                .map_err(|e| decode::DecodeError::Malformed(e.to_string()))
                .and_then(|v| {
                    let s = wrap(v);
                    s.check().map(|()| vec![s])
                });
            let _ = tx.try_send(Input {
                source: id,
                raw: Raw::Decoded(decoded),
            });
        })
        .await
        .map_err(|e| zerr(&e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_far_in_the_future_or_past_are_not_timer_panics() {
        assert_eq!(due_after(10.0, 10.5), Some(Duration::from_millis(500)));
        assert_eq!(due_after(0.0, 1e20), None);
        assert_eq!(due_after(5.0, 1.0), None);
        assert_eq!(due_after(0.0, f64::NAN), None);
    }
}
