//! TLS with the controller's certificate pinned, by a CA/certificate file or a SHA-256
//! fingerprint of the end-entity certificate. Any other certificate is refused.

use crate::error::{Error, Result};
use rustls::client::danger::{HandshakeSignatureValid, ServerCertVerified, ServerCertVerifier};
use rustls::crypto::{CryptoProvider, WebPkiSupportedAlgorithms};
use rustls::pki_types::{CertificateDer, ServerName, UnixTime};
use rustls::{DigitallySignedStruct, RootCertStore, SignatureScheme};
use rustls_pki_types::pem::PemObject;
use sha2::{Digest, Sha256};
use std::sync::Arc;
use tokio::net::TcpStream;
use tokio_rustls::client::TlsStream;

/// What the controller's certificate must be.
#[derive(Clone, PartialEq, Eq)]
pub enum TlsPin {
    /// SHA-256 of the end-entity certificate's DER bytes.
    Sha256([u8; 32]),
    /// Certificates from a PEM file: the server's certificate must be one of them, or chain to
    /// one of them (with the URL host as the name).
    Certificates(Vec<CertificateDer<'static>>),
}

impl std::fmt::Debug for TlsPin {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TlsPin::Sha256(d) => write!(f, "TlsPin::Sha256({})", hex::encode(d)),
            TlsPin::Certificates(c) => write!(f, "TlsPin::Certificates({} certs)", c.len()),
        }
    }
}

impl TlsPin {
    /// From hex (colons and spaces allowed), e.g. `openssl x509 -fingerprint -sha256` output.
    pub fn from_fingerprint_hex(text: &str) -> Result<Self> {
        let clean: String = text
            .trim()
            .trim_start_matches("sha256:")
            .chars()
            .filter(|c| !matches!(c, ':' | ' '))
            .collect();
        let bytes = hex::decode(&clean)
            .map_err(|e| Error::TlsConfig(format!("fingerprint is not hex: {e}")))?;
        let arr: [u8; 32] = bytes
            .try_into()
            .map_err(|_| Error::TlsConfig("a SHA-256 fingerprint has 32 bytes".into()))?;
        Ok(TlsPin::Sha256(arr))
    }

    /// From PEM text holding one or more certificates.
    pub fn from_pem(pem: &[u8]) -> Result<Self> {
        let certs: Vec<CertificateDer<'static>> = CertificateDer::pem_slice_iter(pem)
            .collect::<std::result::Result<_, _>>()
            .map_err(|e| Error::TlsConfig(format!("bad PEM: {e}")))?;
        if certs.is_empty() {
            return Err(Error::TlsConfig("the PEM holds no certificate".into()));
        }
        Ok(TlsPin::Certificates(certs))
    }

    pub fn from_pem_file(path: impl AsRef<std::path::Path>) -> Result<Self> {
        let path = path.as_ref();
        let pem = std::fs::read(path)
            .map_err(|e| Error::TlsConfig(format!("reading {}: {e}", path.display())))?;
        Self::from_pem(&pem)
    }

    /// SHA-256 of a DER certificate, as used by [`TlsPin::Sha256`].
    pub fn fingerprint(der: &[u8]) -> [u8; 32] {
        Sha256::digest(der).into()
    }
}

#[derive(Debug)]
struct PinMismatch(String);
impl std::fmt::Display for PinMismatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}
impl std::error::Error for PinMismatch {}

#[derive(Debug)]
struct PinnedVerifier {
    pin: TlsPin,
    algs: WebPkiSupportedAlgorithms,
    webpki: Option<Arc<rustls::client::WebPkiServerVerifier>>,
}

impl ServerCertVerifier for PinnedVerifier {
    fn verify_server_cert(
        &self,
        end_entity: &CertificateDer<'_>,
        intermediates: &[CertificateDer<'_>],
        server_name: &ServerName<'_>,
        ocsp: &[u8],
        now: UnixTime,
    ) -> std::result::Result<ServerCertVerified, rustls::Error> {
        let mismatch = |why: String| {
            rustls::Error::InvalidCertificate(rustls::CertificateError::Other(rustls::OtherError(
                Arc::new(PinMismatch(why)),
            )))
        };
        match &self.pin {
            TlsPin::Sha256(want) => {
                let got = TlsPin::fingerprint(end_entity.as_ref());
                if &got == want {
                    Ok(ServerCertVerified::assertion())
                } else {
                    Err(mismatch(format!(
                        "certificate sha256 {} does not match the pinned {}",
                        hex::encode(got),
                        hex::encode(want)
                    )))
                }
            }
            TlsPin::Certificates(certs) => {
                if certs.iter().any(|c| c.as_ref() == end_entity.as_ref()) {
                    return Ok(ServerCertVerified::assertion());
                }
                match &self.webpki {
                    Some(v) => v
                        .verify_server_cert(end_entity, intermediates, server_name, ocsp, now)
                        .map_err(|e| {
                            mismatch(format!(
                                "certificate is not the pinned one and does not chain to it: {e}"
                            ))
                        }),
                    None => Err(mismatch("certificate is not the pinned one".into())),
                }
            }
        }
    }

    fn verify_tls12_signature(
        &self,
        message: &[u8],
        cert: &CertificateDer<'_>,
        dss: &DigitallySignedStruct,
    ) -> std::result::Result<HandshakeSignatureValid, rustls::Error> {
        rustls::crypto::verify_tls12_signature(message, cert, dss, &self.algs)
    }

    fn verify_tls13_signature(
        &self,
        message: &[u8],
        cert: &CertificateDer<'_>,
        dss: &DigitallySignedStruct,
    ) -> std::result::Result<HandshakeSignatureValid, rustls::Error> {
        rustls::crypto::verify_tls13_signature(message, cert, dss, &self.algs)
    }

    fn supported_verify_schemes(&self) -> Vec<SignatureScheme> {
        self.algs.supported_schemes()
    }
}

/// The ring provider the workspace standardises on. Its post-quantum gap does not matter
/// here: controllers' TLS stacks (mbedTLS) do not offer hybrid key exchange either.
#[allow(deprecated)]
pub(crate) fn provider() -> Arc<CryptoProvider> {
    Arc::new(rustls::crypto::ring::default_provider())
}

/// The rustls client configuration that enforces `pin`.
pub fn client_config(pin: &TlsPin) -> Result<rustls::ClientConfig> {
    let provider = provider();
    let webpki = match pin {
        TlsPin::Certificates(certs) => {
            let mut roots = RootCertStore::empty();
            let (added, _) = roots.add_parsable_certificates(certs.iter().cloned());
            if added == 0 {
                None
            } else {
                rustls::client::WebPkiServerVerifier::builder_with_provider(
                    Arc::new(roots),
                    provider.clone(),
                )
                .build()
                .ok()
            }
        }
        TlsPin::Sha256(_) => None,
    };
    let verifier = PinnedVerifier {
        pin: pin.clone(),
        algs: provider.signature_verification_algorithms,
        webpki,
    };
    Ok(rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(|e| Error::TlsConfig(e.to_string()))?
        .dangerous()
        .with_custom_certificate_verifier(Arc::new(verifier))
        .with_no_client_auth())
}

pub(crate) async fn connect(
    tcp: TcpStream,
    host: &str,
    pin: &TlsPin,
    addr: &str,
) -> Result<TlsStream<TcpStream>> {
    let config = client_config(pin)?;
    let name = ServerName::try_from(host.to_string())
        .map_err(|e| Error::TlsConfig(format!("host {host:?} is not a valid TLS name: {e}")))?;
    tokio_rustls::TlsConnector::from(Arc::new(config))
        .connect(name, tcp)
        .await
        .map_err(|e| Error::Tls { addr: addr.to_string(), reason: e.to_string() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fingerprint_forms() {
        let hex64 = "AB".repeat(32);
        let colons: String = hex64
            .as_bytes()
            .chunks(2)
            .map(|c| std::str::from_utf8(c).unwrap())
            .collect::<Vec<_>>()
            .join(":");
        assert_eq!(
            TlsPin::from_fingerprint_hex(&hex64).unwrap(),
            TlsPin::from_fingerprint_hex(&colons).unwrap()
        );
        assert!(TlsPin::from_fingerprint_hex("abcd").is_err());
        assert!(TlsPin::from_pem(b"not pem").is_err());
    }
}
