//! Access control: bearer tokens on `/v1` (and, by its own flag, on
//! `/metrics`). The probes stay open. Unset means open: for a trusted
//! network only.
//!
//! Tokens are compared in constant time (every byte of every configured
//! token is looked at, whatever the guess), and never written to a log: the
//! configuration holds them as [`Secret`]s, and a refusal says only why.

use std::sync::Arc;

use axum::extract::{Request, State};
use axum::http::header;
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::config::Secret;
use super::error::ApiError;

/// The tokens one guarded set of routes accepts; empty means open.
#[derive(Clone, Default)]
pub struct Tokens(Arc<Vec<Vec<u8>>>);

impl Tokens {
    /// The tokens of a flag: each value a token, or (starting with `/`) a
    /// file of tokens, one a line, blank lines and `#` comments skipped.
    pub fn load(values: &[Secret]) -> std::io::Result<Tokens> {
        let mut tokens = Vec::new();
        for value in values {
            let value = value.expose().trim();
            if value.starts_with('/') {
                let file = std::fs::read_to_string(value).map_err(|error| {
                    std::io::Error::new(error.kind(), format!("cannot read a token file: {error}"))
                })?;
                tokens.extend(
                    file.lines()
                        .map(str::trim)
                        .filter(|line| !line.is_empty() && !line.starts_with('#'))
                        .map(|line| line.as_bytes().to_vec()),
                );
            } else if !value.is_empty() {
                tokens.push(value.as_bytes().to_vec());
            }
        }
        Ok(Tokens(Arc::new(tokens)))
    }

    pub fn is_open(&self) -> bool {
        self.0.is_empty()
    }

    /// Whether `presented` is one of the tokens, in time that depends only
    /// on the lengths of the configured tokens.
    fn admits(&self, presented: &[u8]) -> bool {
        let mut found = 0u8;
        for token in self.0.iter() {
            found |= constant_time_eq(token, presented);
        }
        found == 1
    }

    /// Checks a request's `Authorization` header.
    pub fn check(&self, request: &Request) -> Result<(), ApiError> {
        if self.is_open() {
            return Ok(());
        }
        let Some(value) = request.headers().get(header::AUTHORIZATION) else {
            return Err(ApiError::Unauthorized {
                reason: "this route needs a bearer token",
            });
        };
        let presented = value
            .as_bytes()
            .strip_prefix(b"Bearer ")
            .or_else(|| value.as_bytes().strip_prefix(b"bearer "))
            .ok_or(ApiError::Unauthorized {
                reason: "the Authorization header is not a bearer token",
            })?;
        if self.admits(presented) {
            Ok(())
        } else {
            Err(ApiError::Unauthorized {
                reason: "the bearer token is not one this server accepts",
            })
        }
    }
}

/// 1 if `a == b`, else 0, looking at every byte of `a` whatever `b` is
/// (only `a`'s length, a configured token's, shows in the time).
fn constant_time_eq(a: &[u8], b: &[u8]) -> u8 {
    let mut difference = u8::from(a.len() != b.len());
    for (index, byte) in a.iter().enumerate() {
        let other = b.get(index).copied().unwrap_or(!*byte);
        difference |= byte ^ other;
    }
    // 1 when no bit differed.
    u8::from(std::hint::black_box(difference) == 0)
}

/// Middleware for a guarded set of routes.
pub async fn require(State(tokens): State<Tokens>, request: Request, next: Next) -> Response {
    match tokens.check(&request) {
        Ok(()) => next.run(request).await,
        Err(error) => error.into_response(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tokens(values: &[&str]) -> Tokens {
        Tokens::load(
            &values
                .iter()
                .map(|v| Secret((*v).to_owned()))
                .collect::<Vec<_>>(),
        )
        .unwrap()
    }

    #[test]
    fn only_a_configured_token_is_admitted() {
        let tokens = tokens(&["alpha-token", "beta"]);
        assert!(tokens.admits(b"alpha-token"));
        assert!(tokens.admits(b"beta"));
        for wrong in [
            &b""[..],
            b"alpha",
            b"alpha-token2",
            b"alpha-tokeN",
            b"bet",
            b"\xffbeta",
        ] {
            assert!(!tokens.admits(wrong), "{wrong:?}");
        }
    }

    #[test]
    fn a_file_of_tokens_is_read_line_by_line() {
        let path =
            std::env::temp_dir().join(format!("motion-design-tokens-{}", std::process::id()));
        std::fs::write(&path, "# rotated monthly\none\n\n  two  \n").unwrap();
        let tokens = tokens(&[path.to_str().unwrap(), "three"]);
        std::fs::remove_file(&path).unwrap();
        assert!(tokens.admits(b"one") && tokens.admits(b"two") && tokens.admits(b"three"));
        assert!(!tokens.admits(b"# rotated monthly"));
        assert!(Tokens::load(&[Secret("/no/such/file".into())]).is_err());
    }

    #[test]
    fn no_tokens_means_open() {
        assert!(tokens(&[]).is_open());
        assert!(tokens(&["", " "]).is_open());
    }
}
