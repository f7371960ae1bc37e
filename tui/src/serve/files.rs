//! The two files `laser serve` trusts: its host key and the
//! authorized-keys file. As OpenSSH's `StrictModes` does, it refuses a
//! host key that others may read (they could pose as the server) and an
//! authorized-keys file, or a directory holding it, that others may write
//! (they could add their own key); a host key is only ever made where
//! there is nothing, never through a symbolic link.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use russh::keys::ssh_key::{AuthorizedKeys, LineEnding, PrivateKey};

/// The host key at `path`, made (Ed25519, 0600, its directory 0700) when
/// there is nothing there.
pub fn host_key(path: &Path) -> Result<PrivateKey> {
    match std::fs::symlink_metadata(path) {
        Ok(meta) if meta.file_type().is_symlink() && !path.exists() => {
            let target = std::fs::read_link(path).unwrap_or_default();
            bail!(
                "--host-key {} is a symbolic link to {}, which does not exist: a host key is \
                 made only where there is nothing (remove the link, or give the key's own path)",
                path.display(),
                target.display()
            );
        }
        Ok(_) => {
            private(path)?;
            PrivateKey::read_openssh_file(path)
                .with_context(|| format!("cannot read the host key {}", path.display()))
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => make_host_key(path),
        Err(e) => Err(e).with_context(|| format!("cannot read the host key {}", path.display())),
    }
}

/// A new host key at `path`, written only if nothing is there when the
/// file is created (`O_EXCL`, which follows no link).
fn make_host_key(path: &Path) -> Result<PrivateKey> {
    if let Some(dir) = path.parent()
        && !dir.as_os_str().is_empty()
        && !dir.exists()
    {
        let mut builder = std::fs::DirBuilder::new();
        builder.recursive(true);
        #[cfg(unix)]
        std::os::unix::fs::DirBuilderExt::mode(&mut builder, 0o700);
        builder
            .create(dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let key = PrivateKey::random(&mut rand::rng(), russh::keys::Algorithm::Ed25519)
        .context("cannot make a host key")?;
    let text = key
        .to_openssh(LineEnding::LF)
        .context("cannot encode the host key")?;
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::mode(&mut options, 0o600);
    let mut file = options.open(path).with_context(|| {
        format!(
            "cannot create the host key {} (a new file only: nothing is overwritten)",
            path.display()
        )
    })?;
    std::io::Write::write_all(&mut file, text.as_bytes())
        .and_then(|()| file.sync_all())
        .with_context(|| format!("cannot write the host key {}", path.display()))?;
    tracing::info!("created the host key {}", path.display());
    Ok(key)
}

/// The bits of a mode that say who may do what, as `ls` and `chmod`
/// write them.
#[cfg(unix)]
fn octal(mode: u32) -> String {
    format!("{:04o}", mode & 0o7777)
}

/// Whether `uid` may own a file this process trusts: this user or root.
#[cfg(unix)]
fn trusted_owner(uid: u32) -> bool {
    uid == 0 || uid == nix::unistd::Uid::effective().as_raw()
}

/// The host key must be this user's (or root's), and nobody else's to
/// read or write.
#[cfg(unix)]
fn private(path: &Path) -> Result<()> {
    use std::os::unix::fs::MetadataExt;
    let meta = std::fs::metadata(path)
        .with_context(|| format!("cannot read the host key {}", path.display()))?;
    if meta.mode() & 0o077 != 0 {
        bail!(
            "the host key {} may be read or written by group or others (mode {}), who could \
             then pose as this server: `chmod 600 {}`",
            path.display(),
            octal(meta.mode()),
            path.display()
        );
    }
    if !trusted_owner(meta.uid()) {
        bail!(
            "the host key {} belongs to uid {}, not to this user (uid {}) or root",
            path.display(),
            meta.uid(),
            nix::unistd::Uid::effective()
        );
    }
    Ok(())
}

#[cfg(not(unix))]
fn private(_path: &Path) -> Result<()> {
    Ok(())
}

/// Why the authorized-keys file at `path` cannot be trusted, if it
/// cannot: it, or the directory holding it, may be written by group or
/// others, or belongs to another user. Checked at start and at each
/// login (the file is read again then).
#[cfg(unix)]
pub fn untrusted(path: &Path) -> Option<String> {
    use std::os::unix::fs::MetadataExt;
    let real = std::fs::canonicalize(path).ok()?;
    let dir = real.parent().map(Path::to_owned).unwrap_or_default();
    for (what, at) in [("", &real), ("the directory ", &dir)] {
        let Ok(meta) = std::fs::metadata(at) else {
            continue;
        };
        let holding = if what.is_empty() {
            String::new()
        } else {
            format!(" (holding {})", path.display())
        };
        if meta.mode() & 0o022 != 0 {
            return Some(format!(
                "{what}{}{holding} is writable by group or others (mode {}), who could add \
                 their own key: `chmod go-w {}`",
                at.display(),
                octal(meta.mode()),
                at.display()
            ));
        }
        if !trusted_owner(meta.uid()) {
            return Some(format!(
                "{what}{}{holding} belongs to uid {}, not to this user (uid {}) or root",
                at.display(),
                meta.uid(),
                nix::unistd::Uid::effective()
            ));
        }
    }
    None
}

/// Never on other systems.
#[cfg(not(unix))]
pub fn untrusted(_path: &Path) -> Option<String> {
    None
}

/// Checks the authorized-keys file now (it is read again at each login):
/// how many keys it lists.
pub fn authorized_keys(path: Option<&Path>) -> Result<(PathBuf, usize)> {
    let Some(path) = path else {
        bail!(
            "--authorized-keys FILE is required: the OpenSSH authorized_keys file of the people \
             who may log in (nobody logs in without a key)"
        );
    };
    let keys = AuthorizedKeys::read_file(path)
        .with_context(|| format!("--authorized-keys {}: cannot read it", path.display()))?;
    if let Some(why) = untrusted(path) {
        bail!("--authorized-keys {}: {why}", path.display());
    }
    if keys.is_empty() {
        bail!("--authorized-keys {}: it lists no key", path.display());
    }
    Ok((path.to_owned(), keys.len()))
}
