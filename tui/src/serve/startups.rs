//! The places of connections not logged in yet (OpenSSH's
//! `MaxStartups`): counted in all and per client address, each given
//! back when its connection logs in or goes.

use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::{Arc, Mutex};

use tokio::sync::oneshot;

use super::shared::Limits;

/// The connections not logged in yet, in all and per address.
#[derive(Default)]
pub(super) struct Startups(Mutex<(usize, HashMap<IpAddr, usize>)>);

/// One connection's place among those not logged in yet, given back
/// when dropped.
pub struct Startup {
    startups: Arc<Startups>,
    ip: IpAddr,
}

/// Why a connection gets no place.
pub(super) enum Full {
    /// The cap on all of them.
    All(usize),
    /// The cap per address.
    Address(usize),
}

impl Startups {
    pub(super) fn begin(self: &Arc<Self>, ip: IpAddr, limits: &Limits) -> Result<Startup, Full> {
        let mut counts = self
            .0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let here = counts.1.get(&ip).copied().unwrap_or(0);
        if counts.0 >= limits.max_startups {
            return Err(Full::All(limits.max_startups));
        }
        if here >= limits.max_startups_per_ip {
            return Err(Full::Address(limits.max_startups_per_ip));
        }
        counts.0 += 1;
        counts.1.insert(ip, here + 1);
        Ok(Startup {
            startups: self.clone(),
            ip,
        })
    }
}

impl Drop for Startup {
    fn drop(&mut self) {
        let mut counts = self
            .startups
            .0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        counts.0 = counts.0.saturating_sub(1);
        if let Some(n) = counts.1.get_mut(&self.ip) {
            *n = n.saturating_sub(1);
            if *n == 0 {
                counts.1.remove(&self.ip);
            }
        }
    }
}

/// A connection on its way to logging in: its place, and how the loop
/// is told that it did.
pub struct Pending {
    _startup: Startup,
    logged_in: oneshot::Sender<()>,
}

impl Pending {
    /// `startup`'s place until `logged_in` is told.
    pub fn new(startup: Startup, logged_in: oneshot::Sender<()>) -> Self {
        Self {
            _startup: startup,
            logged_in,
        }
    }

    /// The key was accepted: the place is given back, the grace time
    /// ends.
    pub fn logged_in(self) {
        let _ = self.logged_in.send(());
    }
}
