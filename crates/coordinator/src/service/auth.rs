//! Every request's token, checked in one tower layer before any handler runs: a request
//! that may not reach its RPC is answered UNAUTHENTICATED (no token, or one this
//! coordinator does not know) or PERMISSION_DENIED (the other role's token), with what to
//! set. gRPC health checking stays open for probes.

use rackfocus_proto::access::{bearer_token, need, Need, Role, TokenDigest};
use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use tonic::codegen::http;
use tonic::Status;

/// The tokens of each role (as digests). A token in both lists holds both roles.
#[derive(Clone, Default)]
pub struct Tokens {
    worker: Vec<TokenDigest>,
    client: Vec<TokenDigest>,
}

impl std::fmt::Debug for Tokens {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Tokens {{ worker: {} tokens, client: {} tokens }}",
            self.worker.len(),
            self.client.len()
        )
    }
}

impl Tokens {
    pub fn new(worker: &[String], client: &[String]) -> Tokens {
        Tokens {
            worker: worker.iter().map(|t| TokenDigest::of(t)).collect(),
            client: client.iter().map(|t| TokenDigest::of(t)).collect(),
        }
    }

    /// Whether `token` holds `role`; every stored digest is compared, so the time taken
    /// does not tell which (if any) matched.
    fn holds(&self, token: &TokenDigest, role: Role) -> bool {
        let list = match role {
            Role::Worker => &self.worker,
            Role::Client => &self.client,
        };
        list.iter().fold(false, |found, d| d.matches(token) | found)
    }

    /// Whether `authorization` carries a client token (the role that may watch the farm).
    pub fn allows_client(&self, authorization: Option<&[u8]>) -> bool {
        authorization
            .and_then(bearer_token)
            .is_some_and(|t| self.holds(&TokenDigest::of(t), Role::Client))
    }

    /// The verdict on a request for `path` carrying `authorization` (if any).
    pub fn check(&self, path: &str, authorization: Option<&[u8]>) -> Result<(), Status> {
        let needed = need(path);
        if needed == Need::Open {
            return Ok(());
        }
        let what = path.rsplit('/').next().unwrap_or(path);
        let Some(token) = authorization.and_then(bearer_token) else {
            return Err(Status::unauthenticated(format!(
                "{what} needs a token: this coordinator requires `authorization: Bearer TOKEN` \
                 (set RACKFOCUS_TOKEN or --token-file)"
            )));
        };
        let digest = TokenDigest::of(token);
        let worker = self.holds(&digest, Role::Worker);
        let client = self.holds(&digest, Role::Client);
        if !(worker || client) {
            return Err(Status::unauthenticated(format!(
                "{what}: the token given is not one of this coordinator's \
                 (check RACKFOCUS_TOKEN or --token-file)"
            )));
        }
        match needed {
            Need::Role(r) if !(if r == Role::Worker { worker } else { client }) => {
                let other = if worker { Role::Worker } else { Role::Client };
                Err(Status::permission_denied(format!(
                    "{what} is for {} tokens (the coordinator's {}), and the token given is a {} token",
                    r.name(),
                    r.flag(),
                    other.name()
                )))
            }
            _ => Ok(()),
        }
    }
}

/// The layer that puts [`Authorize`] in front of every service of the server.
#[derive(Clone)]
pub struct AuthLayer(pub Arc<Tokens>);

impl<S> tower::Layer<S> for AuthLayer {
    type Service = Authorize<S>;
    fn layer(&self, inner: S) -> Authorize<S> {
        Authorize {
            inner,
            tokens: self.0.clone(),
        }
    }
}

/// A service that answers a request it refuses itself and passes the rest on.
#[derive(Clone)]
pub struct Authorize<S> {
    inner: S,
    tokens: Arc<Tokens>,
}

type BoxFuture<T, E> = Pin<Box<dyn Future<Output = Result<T, E>> + Send>>;

impl<S, B, R> tower::Service<http::Request<B>> for Authorize<S>
where
    S: tower::Service<http::Request<B>, Response = http::Response<R>> + Clone + Send + 'static,
    S::Future: Send + 'static,
    R: Default + Send + 'static,
    B: Send + 'static,
{
    type Response = S::Response;
    type Error = S::Error;
    type Future = BoxFuture<Self::Response, Self::Error>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: http::Request<B>) -> Self::Future {
        let verdict = self.tokens.check(
            req.uri().path(),
            req.headers()
                .get(http::header::AUTHORIZATION)
                .map(|v| v.as_bytes()),
        );
        match verdict {
            Ok(()) => {
                // The service that was made ready is the one that is called.
                let clone = self.inner.clone();
                let mut inner = std::mem::replace(&mut self.inner, clone);
                Box::pin(inner.call(req))
            }
            Err(status) => {
                tracing::warn!(path = req.uri().path(), "refused: {}", status.message());
                Box::pin(async move { Ok(status.into_http()) })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tonic::Code;

    #[test]
    fn each_role_reaches_only_its_rpcs() {
        let w = "w".repeat(32);
        let c = "c".repeat(32);
        let t = Tokens::new(std::slice::from_ref(&w), std::slice::from_ref(&c));
        let h = |tok: &str| format!("Bearer {tok}").into_bytes();
        let code = |path: &str, auth: Option<Vec<u8>>| {
            t.check(path, auth.as_deref()).err().map(|s| s.code())
        };
        let report = "/rackfocus.v1.RenderFarm/Report";
        let submit = "/rackfocus.v1.RenderFarm/Submit";
        assert_eq!(code(report, Some(h(&w))), None);
        assert_eq!(code(submit, Some(h(&c))), None);
        assert_eq!(code(report, Some(h(&c))), Some(Code::PermissionDenied));
        assert_eq!(code(submit, Some(h(&w))), Some(Code::PermissionDenied));
        assert_eq!(code(submit, None), Some(Code::Unauthenticated));
        assert_eq!(code(submit, Some(h("nope"))), Some(Code::Unauthenticated));
        assert_eq!(code("/grpc.health.v1.Health/Check", None), None);
        assert_eq!(code("/x.Y/Z", Some(h(&w))), None);
        assert_eq!(code("/x.Y/Z", None), Some(Code::Unauthenticated));
        // One token in both lists holds both roles.
        let both = Tokens::new(std::slice::from_ref(&w), std::slice::from_ref(&w));
        assert!(both.check(submit, Some(&h(&w))).is_ok());
        assert!(both.check(report, Some(&h(&w))).is_ok());
    }
}
