//! TLS on the HTTP and NDJSON TCP listeners, with a self-signed certificate made for the
//! test: a client that trusts it gets answers over both; a plain-text client gets none.

use std::sync::Arc;
use std::time::Duration;

use gridlock::config::Config;
use rustls_pki_types::ServerName;
use serde_json::Value;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio_rustls::TlsConnector;

mod common;
use common::{config, spawn};

fn connector(cert: &rcgen::CertifiedKey<rcgen::KeyPair>) -> TlsConnector {
    let mut roots = rustls::RootCertStore::empty();
    roots.add(cert.cert.der().clone()).unwrap();
    #[allow(deprecated)]
    let provider = rustls::crypto::ring::default_provider();
    let config = rustls::ClientConfig::builder_with_provider(Arc::new(provider))
        .with_safe_default_protocol_versions()
        .unwrap()
        .with_root_certificates(roots)
        .with_no_client_auth();
    TlsConnector::from(Arc::new(config))
}

/// One HTTP/1.1 request over TLS; the status and the JSON body.
async fn https(tls: &TlsConnector, addr: std::net::SocketAddr, request: &str) -> (String, Value) {
    let tcp = TcpStream::connect(addr).await.unwrap();
    let name = ServerName::try_from("localhost").unwrap();
    let mut s = tls.connect(name, tcp).await.unwrap();
    s.write_all(request.as_bytes()).await.unwrap();
    let mut out = Vec::new();
    let _ = s.read_to_end(&mut out).await;
    let text = String::from_utf8(out).unwrap();
    let (head, body) = text.split_once("\r\n\r\n").unwrap();
    (
        head.lines().next().unwrap().to_string(),
        serde_json::from_str(body).unwrap_or(Value::Null),
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn http_and_tcp_over_tls() {
    let dir = tempfile::tempdir().unwrap();
    let cert = rcgen::generate_simple_self_signed(vec!["localhost".to_string()]).unwrap();
    let (cert_path, key_path) = (dir.path().join("cert.pem"), dir.path().join("key.pem"));
    std::fs::write(&cert_path, cert.cert.pem()).unwrap();
    std::fs::write(&key_path, cert.signing_key.serialize_pem()).unwrap();
    let mut c = Config::from_toml(&gridlock::config::fixture::network_toml(
        &gridlock::config::fixture::plain(&["A"]),
        "",
        "",
    ))
    .unwrap();
    c.server.tls_cert = Some(cert_path);
    c.server.tls_key = Some(key_path);
    c.server.header_timeout_s = 2.0;
    let r = spawn(config(&dir.path().join("gridlock.db"), &c)).await;
    let tls = connector(&cert);

    let (status, body) = https(
        &tls,
        r.http_addr,
        "GET /healthz HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n",
    )
    .await;
    assert_eq!(
        (status.as_str(), body["status"].as_str()),
        ("HTTP/1.1 200 OK", Some("ok"))
    );

    // A plot over the NDJSON listener, through TLS.
    let tcp = TcpStream::connect(r.tcp_addr).await.unwrap();
    let mut s = tls
        .connect(ServerName::try_from("localhost").unwrap(), tcp)
        .await
        .unwrap();
    s.write_all(b"{\"radar\":\"A\",\"time\":1700000000,\"range_m\":5000,\"azimuth_deg\":1}\n")
        .await
        .unwrap();
    s.shutdown().await.unwrap();
    let mut seen = 0;
    for _ in 0..500 {
        let (_, radars) = https(
            &tls,
            r.http_addr,
            "GET /api/v1/radars HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n",
        )
        .await;
        seen = radars["radars"][0]["plots_received"].as_u64().unwrap();
        if seen == 1 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert_eq!(seen, 1);

    // Plain text gets no HTTP answer.
    let mut plain = TcpStream::connect(r.http_addr).await.unwrap();
    plain
        .write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        .await
        .unwrap();
    let mut out = Vec::new();
    let _ = tokio::time::timeout(Duration::from_secs(20), plain.read_to_end(&mut out))
        .await
        .expect("closed");
    assert!(!String::from_utf8_lossy(&out).contains("200 OK"));
    r.stop().await;
}
