//! TLS and mutual TLS on both listeners, with certificates made for the test (rcgen): a client
//! that trusts the CA is served on gRPC and HTTPS; plaintext, an untrusted server certificate,
//! a missing or foreign client certificate are refused; bad certificate settings stop start-up
//! with the setting named.

use std::path::{Path, PathBuf};

use holeplan::service::config::ServeConfig;
use holeplan::service::proto;
use holeplan::service::tls::{ClientTls, connect_tls};
use holeplan::service::{Running, start};
use rcgen::{BasicConstraints, CertificateParams, CertifiedIssuer, DnType, IsCa, KeyPair};

struct Pki {
    dir: PathBuf,
}

impl Pki {
    fn path(&self, name: &str) -> String {
        self.dir.join(name).to_string_lossy().into_owned()
    }
}

fn ca(name: &str) -> CertifiedIssuer<'static, KeyPair> {
    let mut p = CertificateParams::new(Vec::<String>::new()).unwrap();
    p.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    p.distinguished_name.push(DnType::CommonName, name);
    CertifiedIssuer::self_signed(p, KeyPair::generate().unwrap()).unwrap()
}

fn leaf(dir: &Path, stem: &str, names: &[&str], issuer: &CertifiedIssuer<'static, KeyPair>) {
    let key = KeyPair::generate().unwrap();
    let mut p =
        CertificateParams::new(names.iter().map(|s| s.to_string()).collect::<Vec<_>>()).unwrap();
    p.distinguished_name.push(DnType::CommonName, stem);
    let cert = p.signed_by(&key, issuer).unwrap();
    std::fs::write(dir.join(format!("{stem}.pem")), cert.pem()).unwrap();
    std::fs::write(dir.join(format!("{stem}.key")), key.serialize_pem()).unwrap();
}

/// A CA with a server certificate (127.0.0.1) and a client certificate, and a second CA with
/// its own client certificate.
fn pki(tag: &str) -> Pki {
    let dir = std::env::temp_dir().join(format!("holeplan-tls-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let good = ca("holeplan test CA");
    let other = ca("someone else's CA");
    std::fs::write(dir.join("ca.pem"), good.pem()).unwrap();
    std::fs::write(dir.join("other-ca.pem"), other.pem()).unwrap();
    leaf(&dir, "server", &["127.0.0.1", "localhost"], &good);
    leaf(&dir, "client", &["robot-controller"], &good);
    leaf(&dir, "stranger", &["robot-controller"], &other);
    Pki { dir }
}

fn config(p: &Pki, mutual: bool) -> ServeConfig {
    ServeConfig {
        grpc_addr: "127.0.0.1:0".into(),
        http_addr: "127.0.0.1:0".into(),
        workers: 1,
        tls_cert: Some(p.path("server.pem")),
        tls_key: Some(p.path("server.key")),
        tls_client_ca: mutual.then(|| p.path("ca.pem")),
        ..Default::default()
    }
}

fn client_tls(p: &Pki, ca: &str, identity: Option<&str>) -> ClientTls {
    let ca = p.path(ca);
    let cert = identity.map(|s| p.path(&format!("{s}.pem")));
    let key = identity.map(|s| p.path(&format!("{s}.key")));
    ClientTls::from_paths(Some(&ca), cert.as_deref(), key.as_deref())
        .unwrap()
        .unwrap()
}

/// GetRobot over gRPC with this TLS material (`None`: plaintext), Ok or the error text.
async fn grpc_call(r: &Running, tls: Option<&ClientTls>) -> Result<(), String> {
    let scheme = if tls.is_some() { "https" } else { "http" };
    let url = format!("{scheme}://127.0.0.1:{}", r.grpc_addr.port());
    let mut c = holeplan::service::client::connect(&url, tls)
        .await
        .map_err(|e| e.to_string())?;
    c.get_robot(proto::GetRobotRequest::default())
        .await
        .map(|_| ())
        .map_err(|s| format!("{:?}: {}", s.code(), s.message()))
}

/// GET /healthz over TLS; the status code, or the error text.
async fn https_healthz(r: &Running, tls: &ClientTls) -> Result<u16, String> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut s = connect_tls(r.http_addr, "127.0.0.1", tls)
        .await
        .map_err(|e| e.to_string())?;
    s.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
        .await
        .map_err(|e| e.to_string())?;
    let mut buf = Vec::new();
    // TLS 1.3 sends the server's verdict on a client certificate after the handshake, so a
    // refusal shows up here, as a read error.
    s.read_to_end(&mut buf).await.map_err(|e| e.to_string())?;
    let text = String::from_utf8_lossy(&buf);
    text.get(9..12)
        .and_then(|c| c.parse().ok())
        .ok_or_else(|| format!("not an HTTP answer: {text:?}"))
}

/// Plain HTTP to a TLS port gets no HTTP answer.
async fn plain_http_answers(r: &Running) -> bool {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let Ok(mut s) = tokio::net::TcpStream::connect(r.http_addr).await else {
        return false;
    };
    let _ = s
        .write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
        .await;
    let mut buf = Vec::new();
    let _ = tokio::time::timeout(std::time::Duration::from_secs(5), s.read_to_end(&mut buf)).await;
    buf.starts_with(b"HTTP/1.1")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tls_serves_trusting_clients_and_refuses_plaintext_and_untrusted() {
    let p = pki("plain");
    let r = start(config(&p, false)).await.unwrap();
    let trusting = client_tls(&p, "ca.pem", None);
    grpc_call(&r, Some(&trusting)).await.unwrap();
    assert_eq!(https_healthz(&r, &trusting).await.unwrap(), 200);
    // Plaintext on either port is not served.
    assert!(grpc_call(&r, None).await.is_err());
    assert!(!plain_http_answers(&r).await);
    // A client that does not trust the server's CA refuses it.
    let doubting = client_tls(&p, "other-ca.pem", None);
    assert!(grpc_call(&r, Some(&doubting)).await.is_err());
    let e = https_healthz(&r, &doubting).await.unwrap_err();
    assert!(e.contains("certificate"), "{e}");
    // Still serving after the refusals.
    grpc_call(&r, Some(&trusting)).await.unwrap();
    r.shutdown.cancel();
    r.done.await.unwrap().unwrap();
    let _ = std::fs::remove_dir_all(&p.dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mutual_tls_needs_a_client_certificate_from_the_client_ca() {
    let p = pki("mutual");
    let r = start(config(&p, true)).await.unwrap();
    let member = client_tls(&p, "ca.pem", Some("client"));
    grpc_call(&r, Some(&member)).await.unwrap();
    assert_eq!(https_healthz(&r, &member).await.unwrap(), 200);
    let anonymous = client_tls(&p, "ca.pem", None);
    assert!(grpc_call(&r, Some(&anonymous)).await.is_err());
    assert!(https_healthz(&r, &anonymous).await.is_err());
    let stranger = client_tls(&p, "ca.pem", Some("stranger"));
    assert!(grpc_call(&r, Some(&stranger)).await.is_err());
    assert!(https_healthz(&r, &stranger).await.is_err());
    grpc_call(&r, Some(&member)).await.unwrap();
    r.shutdown.cancel();
    r.done.await.unwrap().unwrap();
    let _ = std::fs::remove_dir_all(&p.dir);
}

#[tokio::test]
async fn bad_certificate_settings_stop_start_up_naming_the_setting() {
    let p = pki("bad");
    let err = |c: ServeConfig| async move {
        match start(c).await {
            Ok(_) => panic!("started with a bad TLS setting"),
            Err(e) => e,
        }
    };
    use holeplan::service::ServiceFailure::Tls;
    use holeplan::service::tls::TlsError;
    let mut c = config(&p, false);
    c.tls_key = Some(p.path("missing.key"));
    let e = err(c).await;
    assert!(
        matches!(
            &e,
            Tls(TlsError::Read {
                setting: "tls_key",
                ..
            })
        ),
        "{e}"
    );
    let mut c = config(&p, false);
    c.tls_key = Some(p.path("client.key"));
    let e = err(c).await;
    assert!(matches!(&e, Tls(TlsError::KeyMismatch { .. })), "{e}");
    assert!(
        e.to_string().contains("tls_key does not fit tls_cert"),
        "{e}"
    );
    let mut c = config(&p, false);
    c.tls_cert = Some(p.path("server.key"));
    let e = err(c).await;
    assert!(
        matches!(
            &e,
            Tls(TlsError::NoCertificate {
                setting: "tls_cert"
            })
        ),
        "{e}"
    );
    let mut c = config(&p, true);
    c.tls_client_ca = Some(p.path("server.key"));
    let e = err(c).await;
    assert!(
        matches!(
            &e,
            Tls(TlsError::NoCertificate {
                setting: "tls_client_ca"
            })
        ),
        "{e}"
    );
    let mut c = config(&p, false);
    c.tls_key = None;
    let e = err(c).await.to_string();
    assert!(e.contains("tls_cert is set but tls_key is not"), "{e}");
    let _ = std::fs::remove_dir_all(&p.dir);
}
