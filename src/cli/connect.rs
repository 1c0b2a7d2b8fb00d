//! The NatNet connection flags shared by `facebridge inspect --listen` and `facebridge record`
//! (flattened into both with `#[command(flatten)]`), and their one validation into the client
//! driver's [`DriverConfig`].
//!
//! The flags are `Option`s rather than clap defaults so a command can tell "given" from
//! "defaulted" ([`NatNetConnectArgs::given`]): `inspect` refuses them without `--listen`
//! (they would silently do nothing there), and `record --serial` refuses them next to a serial
//! device. The defaults are applied in [`NatNetConnectArgs::driver`] and stated in the help.

use std::net::{Ipv4Addr, SocketAddrV4};

use clap::Args;

use super::CliError;
use crate::io::natnet::DriverConfig;
use crate::io::udp::{DEFAULT_COMMAND_PORT, DEFAULT_DATA_PORT, DEFAULT_MULTICAST_GROUP};
use crate::natnet_client::{ClientConfig, Transport};
use crate::wire::natnet::Version;

/// How to join a live NatNet server.
#[derive(Debug, Clone, Default, Args)]
pub struct NatNetConnectArgs {
    /// The NatNet server's IPv4 address. [default: 127.0.0.1]
    #[arg(long, value_name = "IP")]
    pub server: Option<Ipv4Addr>,

    /// IPv4 address of the local interface facing the server (multicast is joined there).
    /// Default: 127.0.0.1 when the server is on this machine, else required.
    #[arg(long, value_name = "IP")]
    pub local: Option<Ipv4Addr>,

    /// Receive frames by multicast (Motive's default).
    #[arg(long, conflicts_with = "unicast")]
    pub multicast: bool,

    /// Receive frames by unicast (keep-alives are sent every second).
    #[arg(long)]
    pub unicast: bool,

    /// Multicast group (a 3.0+ server's own announcement takes precedence). [default:
    /// 239.255.42.99]
    #[arg(long, value_name = "IP")]
    pub group: Option<Ipv4Addr>,

    /// The server's command port. [default: 1510]
    #[arg(long, value_name = "PORT")]
    pub command_port: Option<u16>,

    /// The data port (a 3.0+ server's own announcement takes precedence). [default: 1511]
    #[arg(long, value_name = "PORT")]
    pub data_port: Option<u16>,
}

impl NatNetConnectArgs {
    /// clap ids of these flags (for `conflicts_with_all` in the commands that flatten them).
    pub const IDS: [&'static str; 7] = [
        "server",
        "local",
        "multicast",
        "unicast",
        "group",
        "command_port",
        "data_port",
    ];

    /// The first flag given on the command line, as the user typed it (`--server`), if any.
    pub fn given(&self) -> Option<&'static str> {
        [
            ("--server", self.server.is_some()),
            ("--local", self.local.is_some()),
            ("--multicast", self.multicast),
            ("--unicast", self.unicast),
            ("--group", self.group.is_some()),
            ("--command-port", self.command_port.is_some()),
            ("--data-port", self.data_port.is_some()),
        ]
        .into_iter()
        .find_map(|(flag, set)| set.then_some(flag))
    }

    /// The server's command address (default 127.0.0.1:1510).
    pub fn server_addr(&self) -> SocketAddrV4 {
        SocketAddrV4::new(
            self.server.unwrap_or(Ipv4Addr::LOCALHOST),
            self.command_port.unwrap_or(DEFAULT_COMMAND_PORT),
        )
    }

    /// Checks the flags and builds the driver configuration; `fallback_version` is the
    /// `--natnet-version` to assume before (or without) a server info. Every error names the
    /// flag and what was expected.
    pub fn driver(&self, fallback_version: Option<Version>) -> Result<DriverConfig, CliError> {
        let server = self.server.unwrap_or(Ipv4Addr::LOCALHOST);
        let local = match self.local {
            Some(l) => l,
            None if server.is_loopback() => Ipv4Addr::LOCALHOST,
            None => {
                return Err(CliError::usage(format!(
                    "--local: required when the server ({server}) is not on this machine: give the IPv4 address of the interface facing it"
                )))
            }
        };
        let command_port = self.command_port.unwrap_or(DEFAULT_COMMAND_PORT);
        let data_port = self.data_port.unwrap_or(DEFAULT_DATA_PORT);
        if command_port == 0 || data_port == 0 {
            return Err(CliError::usage(
                "--command-port/--data-port: expected 1..=65535",
            ));
        }
        let group = self.group.unwrap_or(DEFAULT_MULTICAST_GROUP);
        if !group.is_multicast() {
            return Err(CliError::usage(format!(
                "--group {group}: expected a multicast address (224.0.0.0/4)"
            )));
        }
        let transport = if self.unicast {
            Transport::Unicast
        } else {
            Transport::Multicast { group, data_port }
        };
        let mut client = ClientConfig::new(SocketAddrV4::new(server, command_port), transport);
        client.fallback_version = fallback_version;
        Ok(DriverConfig::new(client, local))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_local_motive_ports_and_multicast() {
        let a = NatNetConnectArgs::default();
        assert_eq!(a.given(), None);
        let d = a.driver(None).unwrap();
        assert_eq!(
            d.client.server,
            SocketAddrV4::new(Ipv4Addr::LOCALHOST, 1510)
        );
        assert_eq!(d.local, Ipv4Addr::LOCALHOST);
        assert_eq!(
            d.client.transport,
            Transport::Multicast {
                group: DEFAULT_MULTICAST_GROUP,
                data_port: 1511
            }
        );
    }

    #[test]
    fn errors_name_the_flag() {
        let remote = NatNetConnectArgs {
            server: Some(Ipv4Addr::new(10, 1, 2, 3)),
            ..Default::default()
        };
        assert_eq!(remote.given(), Some("--server"));
        let e = remote.driver(None).unwrap_err().to_string();
        assert!(e.starts_with("--local"), "{e}");
        let bad_group = NatNetConnectArgs {
            group: Some(Ipv4Addr::new(10, 0, 0, 1)),
            ..Default::default()
        };
        let e = bad_group.driver(None).unwrap_err().to_string();
        assert!(e.starts_with("--group 10.0.0.1"), "{e}");
        let zero = NatNetConnectArgs {
            data_port: Some(0),
            ..Default::default()
        };
        assert!(zero.driver(None).is_err());
        let unicast = NatNetConnectArgs {
            unicast: true,
            ..Default::default()
        };
        assert_eq!(unicast.given(), Some("--unicast"));
        assert_eq!(
            unicast.driver(None).unwrap().client.transport,
            Transport::Unicast
        );
    }
}
