"""`quadscout credentials DIR`: a stack's credentials made ahead of time, for routers on several hosts.

    quadscout credentials DIR [--config C] [--tls HOST ...]

`quadscout up` makes a fresh set per stack by itself. A stack split over hosts, or docker-compose, needs one
set that every router and service shares: this writes, readable only by you (folder 0700, files 0600), a
credential file per role (every service of CONFIG, operator, replay, reader, router) and the routers'
dictionary (common/access.py). With `--tls HOST ...` it also makes a certificate authority, a router
certificate valid for those host names and addresses (and localhost), and a client certificate, for tls/
endpoints with mutual TLS (zenoh.tls_root_ca, zenoh.tls_certificate, zenoh.tls_private_key). docs/security.md,
docs/deployment.md.
"""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import os
import sys
from pathlib import Path

from quadscout.common import access
from quadscout.common.config import ConfigError, load_config

CA, ROUTER_CERT, CLIENT_CERT = "ca", "router", "client"  # <name>.pem (+ <name>.key)
VALID_DAYS = 365


def make_tls(folder: Path, hosts: list[str], days: int = VALID_DAYS) -> dict[str, Path]:
    """A CA, a router certificate for `hosts` (+ localhost, 127.0.0.1) and a client certificate, as PEM files
    in `folder` (keys mode 0600). Returns name → path. Needs the `cryptography` package (the tls extra)."""
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    except ImportError:
        raise SystemExit("quadscout credentials --tls needs the cryptography package: "
                         "pip install 'quadscout[tls]'") from None
    now = datetime.datetime.now(datetime.UTC)
    out: dict[str, Path] = {}

    def name(cn: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    def save(stem: str, key, cert) -> None:
        key_path, cert_path = folder / f"{stem}.key", folder / f"{stem}.pem"
        fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "wb") as fh:
            fh.write(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                       serialization.NoEncryption()))
        cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        out[f"{stem}.key"], out[f"{stem}.pem"] = key_path, cert_path

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (x509.CertificateBuilder().subject_name(name("quadscout stack CA")).issuer_name(name("quadscout stack CA"))
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=days))
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                       content_commitment=False, key_encipherment=False, data_encipherment=False,
                                       key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    save(CA, ca_key, ca)

    def leaf(cn: str, sans: list[str], stem: str) -> None:
        key = ec.generate_private_key(ec.SECP256R1())
        alt: list[x509.GeneralName] = []
        for h in dict.fromkeys(sans):
            try:
                alt.append(x509.IPAddress(ipaddress.ip_address(h)))
            except ValueError:
                alt.append(x509.DNSName(h))
        cert = (x509.CertificateBuilder().subject_name(name(cn)).issuer_name(ca.subject)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=days))
                .add_extension(x509.SubjectAlternativeName(alt), critical=False)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                               critical=False)
                .sign(ca_key, hashes.SHA256()))
        save(stem, key, cert)

    leaf(access.ROUTER_CERT_CN, [*hosts, "localhost", "127.0.0.1"], stem=ROUTER_CERT)
    leaf("quadscout-client", ["localhost"], stem=CLIENT_CERT)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="quadscout credentials", description=__doc__.split("\n\n")[0])
    p.add_argument("folder", metavar="DIR", help="where to write them (created, mode 0700)")
    p.add_argument("--config", default=None, help="stack config (its services are the roles; default configs/default.toml)")
    p.add_argument("--tls", nargs="+", default=None, metavar="HOST",
                   help="also make TLS certificates; the router's is valid for these host names or addresses")
    p.add_argument("--force", action="store_true", help="replace credentials already in DIR")
    args = p.parse_args(argv)
    try:
        cfg = load_config(args.config, check_services=False)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    folder = Path(args.folder)
    if access.has_credentials(folder) and not args.force:
        print(f"error: {folder} already holds credentials (--force replaces them)", file=sys.stderr)
        return 2
    access.make_credentials(folder, access.roles(cfg.stack.services))
    print(f"credentials for {', '.join(access.roles(cfg.stack.services))} in {folder}")
    if args.tls:
        files = make_tls(folder, args.tls)
        print(f"TLS: {', '.join(sorted(files))} (the router's certificate is valid for "
              f"{', '.join([*args.tls, 'localhost', '127.0.0.1'])})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
