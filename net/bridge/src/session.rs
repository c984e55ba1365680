//! The zenoh session of a bridge: who listens where, and how a peer proves who it is.
//!
//! * The robot's bridge listens on the pipeline's `bridge.endpoint` only (no multicast
//!   scouting, no gossip, no default listener); every other side is a zenoh client that
//!   connects to it and listens nowhere.
//! * On loopback the peers share a secret (zenoh's user/password authentication): the robot's
//!   bridge keeps it in an owner-only file under the user's runtime directory, so only the
//!   same user on the same machine can connect — another user's process is refused at the
//!   handshake.
//! * Beyond loopback only TLS with mutual authentication is accepted (`pliant check` refuses
//!   anything else): a peer without a certificate signed by the pipeline's `root_ca` cannot
//!   open a session, so it can neither send targets nor read the arm's state.

use std::io::Write as _;
use std::os::unix::fs::{MetadataExt, OpenOptionsExt, PermissionsExt};
use std::path::PathBuf;

use pliant_runtime::config::{BridgeConfig, Endpoint, TlsConfig, endpoint_is_loopback};
use zenoh::Wait;

/// The user name of the loopback secret.
const USER: &str = "pliant";

/// Which end of the link a session is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    /// The robot's bridge: listens on the endpoint.
    Listen,
    /// A remote group's bridge or a tool: connects to the endpoint.
    Connect,
}

/// Opens the session for `bridge` on `side`.
pub fn open(bridge: &BridgeConfig, side: Side) -> Result<zenoh::Session, String> {
    let config = config(bridge, side)?;
    zenoh::open(config).wait().map_err(|e| {
        format!(
            "cannot {} zenoh endpoint {}: {e}",
            match side {
                Side::Listen => "listen on",
                Side::Connect => "connect to",
            },
            bridge.endpoint
        )
    })
}

/// The zenoh configuration of `side`.
pub fn config(bridge: &BridgeConfig, side: Side) -> Result<zenoh::Config, String> {
    let ep = &bridge.endpoint;
    Endpoint::parse(ep).map_err(|why| format!("bridge endpoint {why}"))?;
    let loopback = endpoint_is_loopback(ep);
    if bridge.tls.is_none() && !loopback {
        return Err(format!(
            "bridge endpoint {ep:?} reaches beyond this machine without TLS: refused (set `tls: Some(Tls(…))` and a `tls/…` endpoint)"
        ));
    }
    let mut c = zenoh::Config::default();
    let mut set = |key: &str, value: String| {
        c.insert_json5(key, &value)
            .map_err(|e| format!("zenoh setting {key} = {value}: {e}"))
    };
    let json = |s: &str| serde_json_string(s);
    match side {
        Side::Listen => {
            set("mode", json("peer"))?;
            set("listen/endpoints", format!("[{}]", json(ep)))?;
            set("connect/endpoints", "[]".into())?;
        }
        Side::Connect => {
            set("mode", json("client"))?;
            set("connect/endpoints", format!("[{}]", json(ep)))?;
            set("listen/endpoints", "[]".into())?;
            // Keep trying while the robot's bridge starts (or restarts).
            set("connect/timeout_ms", "10000".into())?;
            set("connect/exit_on_failure", "true".into())?;
        }
    }
    set("scouting/multicast/enabled", "false".into())?;
    set("scouting/gossip/enabled", "false".into())?;
    // No admin space (zenoh's default, said here so it stays so): peers query frames, nothing
    // about the session.
    set("adminspace/enabled", "false".into())?;
    match (&bridge.tls, side) {
        (Some(tls), side) => tls_settings(tls, side, &mut set)?,
        // zenoh's user/password check runs one way: the listener holds the dictionary and
        // refuses a peer without the password; the connector sends it.
        (None, Side::Listen) => {
            let dictionary = secret_files(ep)?.dictionary(true)?;
            set(
                "transport/auth/usrpwd/dictionary_file",
                json(&dictionary.display().to_string()),
            )?;
        }
        (None, Side::Connect) => {
            let secret = secret_files(ep)?.secret(false)?;
            set("transport/auth/usrpwd/user", json(USER))?;
            set("transport/auth/usrpwd/password", json(&secret))?;
        }
    }
    Ok(c)
}

/// TLS with mutual authentication: both ends present a certificate signed by `root_ca`.
fn tls_settings(
    tls: &TlsConfig,
    side: Side,
    set: &mut dyn FnMut(&str, String) -> Result<(), String>,
) -> Result<(), String> {
    for (what, path) in [
        ("root_ca", &tls.root_ca),
        ("certificate", &tls.certificate),
        ("private_key", &tls.private_key),
    ] {
        if !std::path::Path::new(path).is_file() {
            return Err(format!(
                "TLS {what} {path:?} does not exist (paths are relative to the working directory)"
            ));
        }
    }
    let json = |s: &str| serde_json_string(s);
    set("transport/link/tls/root_ca_certificate", json(&tls.root_ca))?;
    set("transport/link/tls/enable_mtls", "true".into())?;
    match side {
        Side::Listen => {
            set(
                "transport/link/tls/listen_certificate",
                json(&tls.certificate),
            )?;
            set(
                "transport/link/tls/listen_private_key",
                json(&tls.private_key),
            )?;
        }
        Side::Connect => {
            set(
                "transport/link/tls/connect_certificate",
                json(&tls.certificate),
            )?;
            set(
                "transport/link/tls/connect_private_key",
                json(&tls.private_key),
            )?;
        }
    }
    Ok(())
}

/// A JSON string literal.
fn serde_json_string(s: &str) -> String {
    let mut out = String::from("\"");
    for ch in s.chars() {
        match ch {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if (c as u32) < 0x20 => out.push_str(&format!("\\u{:04x}", c as u32)),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// The loopback secret of one endpoint: `<dir>/bridge-<endpoint>.secret` (the password) and
/// `.dict` (zenoh's `user:password` dictionary), both owner-only, in an owner-only folder:
/// `$XDG_RUNTIME_DIR/pliant`, else `/tmp/pliant-<uid>`.
pub struct SecretFiles {
    secret: PathBuf,
    dictionary: PathBuf,
}

/// The secret files of endpoint `endpoint` (the folder is created, owner-only).
pub fn secret_files(endpoint: &str) -> Result<SecretFiles, String> {
    // SAFETY: geteuid has no preconditions.
    let me = unsafe { libc::geteuid() };
    let dir = match std::env::var_os("XDG_RUNTIME_DIR") {
        Some(d) if !d.is_empty() => PathBuf::from(d).join("pliant"),
        _ => PathBuf::from(format!("/tmp/pliant-{me}")),
    };
    if !dir.exists() {
        std::fs::create_dir_all(&dir)
            .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700))
            .map_err(|e| format!("cannot make {} owner-only: {e}", dir.display()))?;
    }
    let m = std::fs::symlink_metadata(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    if !m.is_dir() || m.uid() != me || m.mode() & 0o077 != 0 {
        return Err(format!(
            "{} must be a folder of yours that no one else can read or write (it holds the bridge's secret): `chmod 700 {}`, or remove it",
            dir.display(),
            dir.display()
        ));
    }
    // Keyed on the port: `localhost`, `127.0.0.1` and `[::1]` are all this machine, and a
    // robot listening on one is reached through any of them.
    let name: String = match Endpoint::parse(endpoint) {
        Ok(e) if e.is_loopback() => format!("loopback_{}", e.port),
        _ => endpoint
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
            .collect(),
    };
    Ok(SecretFiles {
        secret: dir.join(format!("bridge-{name}.secret")),
        dictionary: dir.join(format!("bridge-{name}.dict")),
    })
}

impl SecretFiles {
    /// The password: read from its file, or (when `create`, for the listening side) made from
    /// 32 random bytes and written owner-only.
    pub fn secret(&self, create: bool) -> Result<String, String> {
        match read_owner_only(&self.secret)? {
            Some(s) => Ok(s),
            None if create => {
                let mut bytes = [0u8; 32];
                use std::io::Read as _;
                std::fs::File::open("/dev/urandom")
                    .and_then(|mut f| f.read_exact(&mut bytes))
                    .map_err(|e| format!("cannot read /dev/urandom: {e}"))?;
                let s: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
                write_owner_only(&self.secret, &s)?;
                Ok(s)
            }
            None => Err(format!(
                "no bridge secret at {}: on loopback only the user who runs the robot's bridge can connect, once it runs (`pliant run` starts it)",
                self.secret.display()
            )),
        }
    }

    /// zenoh's dictionary file (`pliant:<secret>`), written from the secret.
    pub fn dictionary(&self, create: bool) -> Result<PathBuf, String> {
        let secret = self.secret(create)?;
        write_owner_only(&self.dictionary, &format!("{USER}:{secret}\n"))?;
        Ok(self.dictionary.clone())
    }
}

/// The text of `path` if it exists; refused when another user owns it or others can read it.
fn read_owner_only(path: &std::path::Path) -> Result<Option<String>, String> {
    // SAFETY: geteuid has no preconditions.
    let me = unsafe { libc::geteuid() };
    match std::fs::symlink_metadata(path) {
        Err(_) => Ok(None),
        Ok(m) if !m.is_file() || m.uid() != me || m.mode() & 0o077 != 0 => Err(format!(
            "{} is not an owner-only file of yours: remove it (the bridge writes a new one)",
            path.display()
        )),
        Ok(_) => std::fs::read_to_string(path)
            .map(|s| Some(s.trim().to_string()))
            .map_err(|e| format!("cannot read {}: {e}", path.display())),
    }
}

/// Writes `text` to `path`, owner-only (mode 600), replacing it.
fn write_owner_only(path: &std::path::Path, text: &str) -> Result<(), String> {
    let tmp = path.with_extension(format!("tmp{}", std::process::id()));
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(&tmp)
        .map_err(|e| format!("cannot write {}: {e}", tmp.display()))?;
    f.write_all(text.as_bytes())
        .map_err(|e| format!("cannot write {}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, path).map_err(|e| format!("cannot write {}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_spelling_of_this_machine_finds_the_same_secret() {
        let at = |ep: &str| secret_files(ep).unwrap().secret;
        assert_eq!(at("tcp/127.0.0.1:7447"), at("tcp/localhost:7447"));
        assert_eq!(at("tcp/127.0.0.1:7447"), at("tcp/[::1]:7447"));
        assert_ne!(at("tcp/127.0.0.1:7447"), at("tcp/127.0.0.1:7448"));
    }

    #[test]
    fn a_garbage_endpoint_is_said_to_be_no_endpoint() {
        let e = config(
            &BridgeConfig {
                endpoint: "garbage".into(),
                tls: None,
            },
            Side::Connect,
        )
        .unwrap_err();
        assert!(e.contains("not a zenoh TCP or TLS endpoint"), "{e}");
    }
}
