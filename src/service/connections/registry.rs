//! The table of open connections: what each is doing, so that at the
//! connection cap the server can close one that is only waiting, and how
//! many each client address holds.
//!
//! A connection is `Busy` from the moment hyper hands the service a request
//! (its head is complete) until the response's body has been written or
//! dropped; otherwise it is `Waiting` for its next request head. A waiting
//! connection holds nothing a client is owed, so closing it loses nothing:
//! at the cap the one that has waited longest is closed first, and a client
//! that sends a whole request is served at once, however many connections
//! others hold open by trickling their heads.
//!
//! Only a connection that is starved may be evicted: one whose socket,
//! read since it began waiting, had nothing more to give (the client owes
//! the rest of its head). A connection just accepted, or just done with a
//! response, has not been read yet: its whole request may be waiting in the
//! socket. Without this rule a burst of accepts (a flood of reconnecting
//! slowloris clients) evicted connections whose tasks had not yet run,
//! among them the one client with a whole request.

use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use tokio::sync::Notify;

use crate::service::lock;

const WAITING: u8 = 0;
const BUSY: u8 = 1;
const EVICTED: u8 = 2;

/// One open connection, shared by its task, its I/O and its requests.
#[derive(Debug)]
pub struct Connection {
    id: u64,
    peer: Option<IpAddr>,
    /// The registry's clock, for "how long" questions without a syscall.
    epoch: Instant,
    state: AtomicU8,
    /// When it last began waiting for a head (milliseconds since `epoch`).
    waiting_since: AtomicU64,
    /// Bytes of the head now arriving, and when its first byte came (ms
    /// since `epoch`, plus one: zero means no byte yet).
    head_bytes: AtomicU64,
    head_started: AtomicU64,
    /// Set when a read since it began waiting found no more bytes.
    starved: AtomicBool,
    /// Set when a response left part of its request unread: the close
    /// then waits for the client's end of the stream (lingering close).
    linger: AtomicBool,
    evict: Notify,
    /// The registry's: woken when this connection may be evicted.
    changed: Arc<Notify>,
}

impl Connection {
    fn now_ms(&self) -> u64 {
        u64::try_from(self.epoch.elapsed().as_millis()).unwrap_or(u64::MAX)
    }

    /// A request head is complete and being served; false if the
    /// connection was evicted just before (its task is closing it).
    pub fn begin_request(&self) -> bool {
        self.state
            .compare_exchange(WAITING, BUSY, Ordering::AcqRel, Ordering::Acquire)
            .is_ok()
    }

    /// The response is written (or dropped): wait for the next head.
    pub fn end_request(&self) {
        self.starved.store(false, Ordering::Relaxed);
        self.head_bytes.store(0, Ordering::Relaxed);
        self.head_started.store(0, Ordering::Relaxed);
        self.waiting_since.store(self.now_ms(), Ordering::Relaxed);
        let _ = self
            .state
            .compare_exchange(BUSY, WAITING, Ordering::AcqRel, Ordering::Acquire);
    }

    /// Counts bytes read from the client while it is sending a head.
    pub fn heard(&self, bytes: usize) {
        if bytes == 0 || self.state.load(Ordering::Relaxed) != WAITING {
            return;
        }
        if self.head_started.load(Ordering::Relaxed) == 0 {
            self.head_started
                .store(self.now_ms().saturating_add(1), Ordering::Relaxed);
        }
        self.head_bytes.fetch_add(bytes as u64, Ordering::Relaxed);
    }

    /// True when a head has been arriving for at least a second at fewer
    /// than `min_rate` bytes a second on average.
    pub fn head_too_slow(&self, min_rate: u64) -> bool {
        let started = self.head_started.load(Ordering::Relaxed);
        if min_rate == 0 || started == 0 || self.state.load(Ordering::Relaxed) != WAITING {
            return false;
        }
        let elapsed_ms = self.now_ms().saturating_sub(started - 1);
        elapsed_ms >= 1000
            && self.head_bytes.load(Ordering::Relaxed).saturating_mul(1000)
                < min_rate.saturating_mul(elapsed_ms)
    }

    /// A read found the socket empty: while waiting for a head, the
    /// connection may now be evicted (the registry hears of it once).
    pub fn starving(&self) {
        if self.state.load(Ordering::Relaxed) == WAITING
            && !self.starved.swap(true, Ordering::AcqRel)
        {
            self.changed.notify_waiters();
        }
    }

    pub fn set_linger(&self) {
        self.linger.store(true, Ordering::Relaxed);
    }

    pub fn lingers(&self) -> bool {
        self.linger.load(Ordering::Relaxed)
    }

    /// Completes when the registry chose this connection to close.
    pub async fn evicted(&self) {
        loop {
            let notified = self.evict.notified();
            if self.state.load(Ordering::Acquire) == EVICTED {
                return;
            }
            notified.await;
        }
    }

    /// Marks a waiting connection evicted and wakes its task; false if it
    /// became busy in the meantime.
    fn evict(&self) -> bool {
        let evicted = self
            .state
            .compare_exchange(WAITING, EVICTED, Ordering::AcqRel, Ordering::Acquire)
            .is_ok();
        if evicted {
            self.evict.notify_one();
        }
        evicted
    }
}

/// Why a new connection is not served.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Refusal {
    /// Its address already holds `--max-connections-per-ip` connections.
    PerAddress { limit: usize },
}

#[derive(Default)]
struct Table {
    open: HashMap<u64, Arc<Connection>>,
    per_address: HashMap<IpAddr, usize>,
    next_id: u64,
}

/// The open connections; cheap to share.
pub struct Registry {
    max_connections: usize,
    max_per_address: Option<usize>,
    epoch: Instant,
    table: Mutex<Table>,
    /// Woken whenever a connection closes or becomes evictable, for an
    /// accept loop that found none to evict at the cap.
    changed: Arc<Notify>,
}

impl Registry {
    pub fn new(max_connections: usize, max_per_address: Option<usize>) -> Registry {
        Registry {
            max_connections,
            max_per_address,
            epoch: Instant::now(),
            table: Mutex::new(Table::default()),
            changed: Arc::new(Notify::new()),
        }
    }

    /// Enrols a new connection from `peer`, or refuses it.
    pub fn open(&self, peer: Option<IpAddr>) -> Result<Arc<Connection>, Refusal> {
        let mut table = lock(&self.table);
        if let (Some(limit), Some(address)) = (self.max_per_address, peer) {
            let held = table.per_address.get(&address).copied().unwrap_or(0);
            if held >= limit {
                return Err(Refusal::PerAddress { limit });
            }
        }
        let id = table.next_id;
        table.next_id += 1;
        let connection = Arc::new(Connection {
            id,
            peer,
            epoch: self.epoch,
            state: AtomicU8::new(WAITING),
            waiting_since: AtomicU64::new(0),
            head_bytes: AtomicU64::new(0),
            head_started: AtomicU64::new(0),
            starved: AtomicBool::new(false),
            linger: AtomicBool::new(false),
            evict: Notify::new(),
            changed: Arc::clone(&self.changed),
        });
        connection
            .waiting_since
            .store(connection.now_ms(), Ordering::Relaxed);
        table.open.insert(id, Arc::clone(&connection));
        if let Some(address) = peer {
            *table.per_address.entry(address).or_insert(0) += 1;
        }
        Ok(connection)
    }

    /// Forgets a connection that has closed.
    pub fn close(&self, connection: &Connection) {
        let mut table = lock(&self.table);
        if table.open.remove(&connection.id).is_some()
            && let Some(address) = connection.peer
            && let Some(held) = table.per_address.get_mut(&address)
        {
            *held -= 1;
            if *held == 0 {
                table.per_address.remove(&address);
            }
        }
        drop(table);
        self.changed.notify_waiters();
    }

    /// A connection started waiting for its next head (it may be evicted now).
    pub fn waiting(&self) {
        self.changed.notify_waiters();
    }

    pub fn len(&self) -> usize {
        lock(&self.table).open.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Returns once there is room for one more connection: at once below
    /// the cap; at the cap, once the starved connection that has waited
    /// longest for a head is told to close (or, none being starved, once
    /// one closes or starves).
    pub async fn make_room(&self) {
        loop {
            let changed = self.changed.notified();
            if self.evict_if_full() {
                return;
            }
            changed.await;
        }
    }

    /// True when there is room, making it by an eviction if need be.
    fn evict_if_full(&self) -> bool {
        let table = lock(&self.table);
        if table.open.len() < self.max_connections {
            return true;
        }
        let mut candidates: Vec<&Arc<Connection>> = table
            .open
            .values()
            .filter(|c| {
                c.state.load(Ordering::Relaxed) == WAITING && c.starved.load(Ordering::Relaxed)
            })
            .collect();
        candidates.sort_by_key(|c| c.waiting_since.load(Ordering::Relaxed));
        // One evicted connection makes room for one new one; it leaves the
        // table when its task has closed it, a moment later.
        candidates.into_iter().any(|c| c.evict())
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;

    const HOME: Option<IpAddr> = Some(IpAddr::V4(std::net::Ipv4Addr::LOCALHOST));

    #[tokio::test]
    async fn at_the_cap_the_longest_waiting_connection_is_evicted() {
        let registry = Registry::new(4, None);
        let oldest = registry.open(HOME).unwrap();
        std::thread::sleep(Duration::from_millis(3));
        let busy = registry.open(HOME).unwrap();
        assert!(busy.begin_request());
        let newer = registry.open(HOME).unwrap();
        // Never read yet: its whole request may be in the socket.
        let unread = registry.open(HOME).unwrap();
        oldest.starving();
        newer.starving();
        // Full: making room evicts the oldest waiting one, not the busy one.
        registry.make_room().await;
        tokio::time::timeout(Duration::from_secs(1), oldest.evicted())
            .await
            .expect("the oldest waiting connection is evicted");
        assert!(!busy.begin_request(), "still busy, not evicted");
        assert!(
            !oldest.begin_request(),
            "an evicted connection serves no request"
        );
        registry.close(&oldest);
        assert_eq!(registry.len(), 3);
        assert!(newer.begin_request());
        assert!(
            unread.begin_request(),
            "an unread connection is never evicted"
        );
    }

    #[tokio::test]
    async fn when_all_are_busy_room_comes_when_one_starts_waiting() {
        let registry = Arc::new(Registry::new(1, None));
        let only = registry.open(HOME).unwrap();
        assert!(only.begin_request());
        // A read while busy does not make it evictable.
        only.starving();
        let waiter = {
            let registry = Arc::clone(&registry);
            tokio::spawn(async move { registry.make_room().await })
        };
        tokio::time::sleep(Duration::from_millis(50)).await;
        assert!(!waiter.is_finished(), "no room while the only one is busy");
        only.end_request();
        registry.waiting();
        tokio::time::sleep(Duration::from_millis(50)).await;
        assert!(
            !waiter.is_finished(),
            "done with a response, not yet read again"
        );
        only.starving();
        tokio::time::timeout(Duration::from_secs(1), waiter)
            .await
            .expect("room once it waits")
            .unwrap();
    }

    #[test]
    fn an_address_holds_at_most_its_share() {
        let registry = Registry::new(100, Some(2));
        let a = registry.open(HOME).unwrap();
        let _b = registry.open(HOME).unwrap();
        assert_eq!(
            registry.open(HOME).unwrap_err(),
            Refusal::PerAddress { limit: 2 }
        );
        let other = Some(IpAddr::V4(std::net::Ipv4Addr::new(127, 0, 0, 2)));
        assert!(
            registry.open(other).is_ok(),
            "other addresses are not held back"
        );
        registry.close(&a);
        assert!(
            registry.open(HOME).is_ok(),
            "a closed connection frees its share"
        );
    }

    /// A connection whose head began `age` ago and has brought `bytes`.
    fn head_begun(age: Duration, bytes: u64) -> Connection {
        Connection {
            id: 0,
            peer: None,
            epoch: Instant::now() - age,
            state: AtomicU8::new(WAITING),
            waiting_since: AtomicU64::new(0),
            head_bytes: AtomicU64::new(bytes),
            head_started: AtomicU64::new(1),
            starved: AtomicBool::new(true),
            linger: AtomicBool::new(false),
            evict: Notify::new(),
            changed: Arc::new(Notify::new()),
        }
    }

    #[test]
    fn a_head_trickling_below_the_rate_is_too_slow() {
        let registry = Registry::new(10, None);
        let fresh = registry.open(HOME).unwrap();
        assert!(!fresh.head_too_slow(100), "no head begun: idle, not slow");
        fresh.heard(20);
        assert!(!fresh.head_too_slow(100), "under a second: not yet judged");

        let slow = head_begun(Duration::from_secs(2), 20);
        assert!(slow.head_too_slow(100), "20 bytes in 2 s is below 100 B/s");
        assert!(!slow.head_too_slow(5), "but above 5 B/s");
        assert!(!slow.head_too_slow(0), "0 turns the rule off");
        let steady = head_begun(Duration::from_secs(2), 400);
        assert!(
            !steady.head_too_slow(100),
            "400 bytes in 2 s is fast enough"
        );
        // A busy connection is reading a body, not a head.
        slow.state.store(BUSY, Ordering::Relaxed);
        assert!(!slow.head_too_slow(100));
    }
}
