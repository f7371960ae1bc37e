//! A headless SSH client of `laser serve`: logs in with a key, asks for a
//! pty and a shell, and hands back the channel (for `laser bench` and the
//! tests, which read the screen from its bytes).

use std::sync::Arc;

use anyhow::{Context, Result, bail};
use russh::Channel;
use russh::client::{self, Handle, Msg};
use russh::keys::{PrivateKey, PrivateKeyWithHashAlg, PublicKeyOrCertificate};
use tokio::io::{AsyncRead, AsyncWrite};

/// Trusts the server it reaches (the tests and the bench make it).
pub struct TrustAny;

impl client::Handler for TrustAny {
    type Error = russh::Error;

    async fn check_server_key(
        &mut self,
        _key: &PublicKeyOrCertificate,
    ) -> Result<bool, Self::Error> {
        Ok(true)
    }
}

/// A logged-in session with a dashboard on its channel.
pub struct Client {
    /// The SSH connection.
    pub handle: Handle<TrustAny>,
    /// The shell channel the dashboard draws on.
    pub channel: Channel<Msg>,
}

/// Logs in to `addr` as `user` with `key`, with a `cols` x `rows` pty;
/// an error when the server refuses the key.
pub async fn connect(
    addr: std::net::SocketAddr,
    key: PrivateKey,
    user: &str,
    cols: u32,
    rows: u32,
) -> Result<Client> {
    let stream = tokio::net::TcpStream::connect(addr)
        .await
        .with_context(|| format!("cannot reach {addr}"))?;
    let handle = login(stream, Arc::new(client::Config::default()), key, user).await?;
    shell(handle, cols, rows).await
}

/// Logs in as `user` with `key` over `stream` (a connection to the
/// server); an error when the server refuses the key.
pub async fn login<S>(
    stream: S,
    config: Arc<client::Config>,
    key: PrivateKey,
    user: &str,
) -> Result<Handle<TrustAny>>
where
    S: AsyncRead + AsyncWrite + Unpin + Send + 'static,
{
    let mut handle = client::connect_stream(config, stream, TrustAny)
        .await
        .context("no SSH session")?;
    let hash = handle.best_supported_rsa_hash().await?.flatten();
    let auth = handle
        .authenticate_publickey(user, PrivateKeyWithHashAlg::new(Arc::new(key), hash))
        .await?;
    if !auth.success() {
        bail!("the server refused the key");
    }
    Ok(handle)
}

/// A dashboard on a new channel of `handle`: a `cols` x `rows` pty and a
/// shell.
pub async fn shell(handle: Handle<TrustAny>, cols: u32, rows: u32) -> Result<Client> {
    let channel = handle.channel_open_session().await?;
    channel
        .request_pty(false, "xterm-256color", cols, rows, 0, 0, &[])
        .await?;
    channel.request_shell(false).await?;
    Ok(Client { handle, channel })
}
