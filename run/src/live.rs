//! The live view's side of a run that the launcher and the bridge share: where it listens, and
//! the counts the bridge reports when it ends.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt;
use std::net::{SocketAddr, ToSocketAddrs};

/// Foxglove's default WebSocket address.
pub const DEFAULT_LIVE_ADDRESS: &str = "127.0.0.1:8765";
/// Samples forwarded per topic and second of wall time, by default.
pub const DEFAULT_LIVE_RATE_HZ: f64 = 100.0;

/// Where the live view listens: `HOST:PORT`, the host a name or an address (`[::1]:8765`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LiveAddress {
    pub host: String,
    pub port: u16,
}

/// Why a `--live` address was refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AddressError(String);

impl fmt::Display for AddressError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for AddressError {}

impl LiveAddress {
    /// The socket addresses the host resolves to (at least one).
    pub fn resolve(&self) -> Result<Vec<SocketAddr>, AddressError> {
        let found: Vec<SocketAddr> = (self.host.as_str(), self.port)
            .to_socket_addrs()
            .map_err(|e| AddressError(format!("cannot resolve host `{}`: {e}", self.host)))?
            .collect();
        if found.is_empty() {
            return Err(AddressError(format!(
                "host `{}` resolves to no address",
                self.host
            )));
        }
        Ok(found)
    }

    /// The URL a Foxglove client opens.
    pub fn url(&self) -> String {
        if self.host.contains(':') {
            format!("ws://[{}]:{}", self.host, self.port)
        } else {
            format!("ws://{}:{}", self.host, self.port)
        }
    }
}

impl fmt::Display for LiveAddress {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.host.contains(':') {
            write!(f, "[{}]:{}", self.host, self.port)
        } else {
            write!(f, "{}:{}", self.host, self.port)
        }
    }
}

impl std::str::FromStr for LiveAddress {
    type Err = AddressError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = |why: &str| {
            AddressError(format!(
                "`{s}` is not a HOST:PORT address ({why}); for example {DEFAULT_LIVE_ADDRESS}"
            ))
        };
        let (host, port) = s.rsplit_once(':').ok_or_else(|| bad("no port"))?;
        let host = match host.strip_prefix('[') {
            Some(inner) => inner
                .strip_suffix(']')
                .ok_or_else(|| bad("an IPv6 host is written [ADDRESS]"))?,
            None if host.contains(':') => return Err(bad("an IPv6 host is written [ADDRESS]")),
            None => host,
        };
        if host.is_empty() {
            return Err(bad("no host"));
        }
        let port: u16 = port
            .parse()
            .map_err(|_| bad("the port is a number from 0 to 65535"))?;
        Ok(Self {
            host: host.to_owned(),
            port,
        })
    }
}

/// What the live bridge prints as JSON when it ends: samples per topic taken from the stack
/// and handed to the WebSocket server, and the clients it served.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LiveReport {
    /// Samples received per topic.
    pub received: BTreeMap<String, u64>,
    /// Samples handed to the server per topic (after the rate limit).
    pub forwarded: BTreeMap<String, u64>,
    /// Ticks missing per topic from what the bridge received while it was subscribed (it fell
    /// behind and its queue overflowed), less those the plant skipped after overruns.
    pub lost: BTreeMap<String, u64>,
    /// Clients that connected over the run.
    pub connections: u64,
    /// The most clients connected at once.
    pub peak_clients: u64,
    /// Times the server dropped a slow client's oldest messages, as Foxglove's SDK reports it
    /// (at most once every 30 s; it does not say how many messages).
    pub outbox_overflows: u64,
    /// The bridge's CPU time over its life [s], every thread.
    pub cpu_s: f64,
    /// Its life, from start to report [s].
    pub wall_s: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses_parse_with_names_and_ipv6() {
        let a: LiveAddress = "127.0.0.1:8765".parse().unwrap();
        assert_eq!((a.host.as_str(), a.port), ("127.0.0.1", 8765));
        assert_eq!(a.url(), "ws://127.0.0.1:8765");
        let b: LiveAddress = "[::1]:9000".parse().unwrap();
        assert_eq!((b.host.as_str(), b.port), ("::1", 9000));
        assert_eq!(b.to_string(), "[::1]:9000");
        assert_eq!(b.url(), "ws://[::1]:9000");
        let c: LiveAddress = "localhost:0".parse().unwrap();
        assert!(!c.resolve().unwrap().is_empty());
    }

    #[test]
    fn bad_addresses_say_what_is_wrong() {
        for (bad, why) in [
            ("8765", "no port"),
            (":8765", "no host"),
            ("localhost:http", "the port is a number"),
            ("localhost:70000", "the port is a number"),
            ("::1:8765", "IPv6"),
            ("[::1:8765", "IPv6"),
        ] {
            let e = bad.parse::<LiveAddress>().unwrap_err().to_string();
            assert!(e.contains(why) && e.contains(bad), "{bad}: {e}");
        }
        let nowhere: LiveAddress = "no-such-host.invalid:8765".parse().unwrap();
        assert!(nowhere.resolve().is_err());
    }
}
