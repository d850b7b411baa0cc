//! `motion-design healthcheck`: a container HEALTHCHECK for an image without
//! curl. One plain HTTP/1.1 GET; healthy means a 2xx status line.

use std::process::ExitCode;
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

use super::config::HealthcheckArgs;

#[derive(Debug, thiserror::Error)]
pub enum HealthcheckError {
    #[error("only http:// URLs are supported, got {0:?}")]
    UnsupportedUrl(String),
    #[error("cannot reach the server: {0}")]
    Io(#[from] std::io::Error),
    #[error("the answer is not HTTP: {0:?}")]
    NotHttp(String),
    #[error("the server answered {0}")]
    Unhealthy(u16),
    #[error("no answer within {0:?}")]
    Timeout(Duration),
}

/// Probes `args.url`: exit 0 when healthy, 1 otherwise (with the reason on stderr).
pub fn healthcheck(args: &HealthcheckArgs) -> ExitCode {
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(runtime) => runtime,
        Err(error) => {
            eprintln!("healthcheck: cannot start: {error}");
            return ExitCode::FAILURE;
        }
    };
    match runtime.block_on(check(&args.url, args.timeout)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("healthcheck: {}: {error}", args.url);
            ExitCode::FAILURE
        }
    }
}

/// `Ok` when `url` answers a GET with a 2xx status within `limit`.
pub async fn check(url: &str, limit: Duration) -> Result<(), HealthcheckError> {
    let status = tokio::time::timeout(limit, status_of(url))
        .await
        .map_err(|_| HealthcheckError::Timeout(limit))??;
    if (200..300).contains(&status) {
        Ok(())
    } else {
        Err(HealthcheckError::Unhealthy(status))
    }
}

async fn status_of(url: &str) -> Result<u16, HealthcheckError> {
    let rest = url
        .strip_prefix("http://")
        .ok_or_else(|| HealthcheckError::UnsupportedUrl(url.to_owned()))?;
    let (authority, path) = match rest.find('/') {
        Some(slash) => rest.split_at(slash),
        None => (rest, "/healthz"),
    };
    if authority.is_empty() {
        return Err(HealthcheckError::UnsupportedUrl(url.to_owned()));
    }
    // `host:port` or `[v6]:port` as they are; otherwise HTTP's port 80.
    let has_port = authority
        .rsplit_once(':')
        .is_some_and(|(host, port)| !port.is_empty() && !host.is_empty() && !port.contains(']'));
    let target = if has_port {
        authority.to_owned()
    } else {
        format!("{authority}:80")
    };
    let mut stream = TcpStream::connect(target).await?;
    let request = format!(
        "GET {path} HTTP/1.1\r\nHost: {authority}\r\nUser-Agent: motion-design-healthcheck\r\nConnection: close\r\n\r\n"
    );
    stream.write_all(request.as_bytes()).await?;
    let mut head = Vec::with_capacity(256);
    let mut chunk = [0u8; 256];
    while !head.windows(2).any(|w| w == b"\r\n") && head.len() < 4096 {
        let read = stream.read(&mut chunk).await?;
        if read == 0 {
            break;
        }
        head.extend_from_slice(&chunk[..read]);
    }
    let line = String::from_utf8_lossy(&head);
    let status_line = line.lines().next().unwrap_or_default();
    let mut parts = status_line.split_whitespace();
    match (
        parts.next(),
        parts.next().and_then(|s| s.parse::<u16>().ok()),
    ) {
        (Some(version), Some(status)) if version.starts_with("HTTP/") => Ok(status),
        _ => Err(HealthcheckError::NotHttp(status_line.to_owned())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn only_http_urls_are_probed() {
        let error = check("https://example.invalid/healthz", Duration::from_secs(1)).await;
        assert!(matches!(error, Err(HealthcheckError::UnsupportedUrl(_))));
    }

    #[tokio::test]
    async fn a_closed_port_is_unhealthy() {
        // Bind and drop to find a port nobody listens on.
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let error = check(
            &format!("http://127.0.0.1:{port}/healthz"),
            Duration::from_secs(2),
        )
        .await;
        assert!(matches!(error, Err(HealthcheckError::Io(_))), "{error:?}");
    }
}
