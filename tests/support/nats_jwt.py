"""A NATS operator, an account and its users as JWTs, for a real server in operator mode.

What `nsc` would make, signed here with the ``nkeys`` package (ed25519): the operator JWT and
the account JWT go into the server's configuration (a memory resolver), each user gets a
``.creds`` file (its JWT and its nkey seed), the file ``cdmsense serve --nats-creds`` takes.
The claims are the NATS JWT v2 ones (``nats.type`` operator / account / user); the account's
limits enable JetStream, which the rig's buckets and streams need.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

UNLIMITED = -1
_HEADER = {"typ": "JWT", "alg": "ed25519-nkey"}


def _b64(data: bytes) -> str:
    return base64.urlsafe_b64encode(data).rstrip(b"=").decode()


@dataclass(frozen=True)
class Identity:
    """One nkey: its seed (secret) and its public key."""

    seed: bytes
    public: str

    @classmethod
    def new(cls, prefix: int) -> Identity:
        import nkeys

        seed = nkeys.encode_seed(os.urandom(32), prefix)
        return cls(seed, nkeys.from_seed(bytearray(seed)).public_key.decode())

    def sign_jwt(self, subject: str, name: str, nats: dict[str, Any]) -> str:
        import nkeys

        claims: dict[str, Any] = {"iat": int(time.time()), "iss": self.public, "name": name,
                                  "sub": subject, "nats": {**nats, "version": 2}}
        # The jti is the claims' own digest, as the Go library makes it.
        claims["jti"] = base64.b32encode(
            hashlib.sha256(json.dumps(claims, sort_keys=True).encode()).digest()
        ).decode().rstrip("=")
        signing_input = f"{_b64(json.dumps(_HEADER).encode())}.{_b64(json.dumps(claims).encode())}"
        signature = nkeys.from_seed(bytearray(self.seed)).sign(signing_input.encode())
        return f"{signing_input}.{_b64(signature)}"


@dataclass(frozen=True)
class JwtLab:
    """An operator with one account (JetStream on); :meth:`creds` mints users of it."""

    operator: Identity
    account: Identity
    system: Identity
    operator_jwt: str
    account_jwt: str
    system_jwt: str

    @classmethod
    def new(cls, account_name: str = "LAB") -> JwtLab:
        import nkeys

        operator = Identity.new(nkeys.PREFIX_BYTE_OPERATOR)
        account = Identity.new(nkeys.PREFIX_BYTE_ACCOUNT)
        # The server's own account (JetStream needs one in operator mode).
        system = Identity.new(nkeys.PREFIX_BYTE_ACCOUNT)
        operator_jwt = operator.sign_jwt(operator.public, "cdmsense-test-operator",
                                         {"type": "operator", "system_account": system.public})
        limits = {"subs": UNLIMITED, "data": UNLIMITED, "payload": UNLIMITED,
                  "imports": UNLIMITED, "exports": UNLIMITED, "wildcards": True,
                  "conn": UNLIMITED, "leaf": UNLIMITED, "mem_storage": UNLIMITED,
                  "disk_storage": UNLIMITED, "streams": UNLIMITED, "consumer": UNLIMITED}
        account_jwt = operator.sign_jwt(account.public, account_name,
                                        {"type": "account", "limits": limits})
        system_jwt = operator.sign_jwt(system.public, "SYS", {"type": "account"})
        return cls(operator, account, system, operator_jwt, account_jwt, system_jwt)

    def server_config(self) -> str:
        """The operator-mode lines of a nats-server configuration (memory resolver)."""
        return (f"operator: {self.operator_jwt}\n"
                f"system_account: {self.system.public}\n"
                "resolver: MEMORY\n"
                f"resolver_preload: {{ {self.account.public}: {self.account_jwt}, "
                f"{self.system.public}: {self.system_jwt} }}\n")

    def creds(self, folder: Path, name: str, *, signer: Identity | None = None) -> Path:
        """A ``.creds`` file for a new user ``name`` of the account (or of ``signer``, to make
        one the server must refuse)."""
        import nkeys

        user = Identity.new(nkeys.PREFIX_BYTE_USER)
        issuer = signer or self.account
        user_jwt = issuer.sign_jwt(user.public, name,
                                   {"type": "user", "pub": {}, "sub": {}, "subs": UNLIMITED,
                                    "data": UNLIMITED, "payload": UNLIMITED})
        path = folder / f"{name}.creds"
        path.write_text("-----BEGIN NATS USER JWT-----\n"
                        f"{user_jwt}\n"
                        "------END NATS USER JWT------\n\n"
                        "-----BEGIN USER NKEY SEED-----\n"
                        f"{user.seed.decode()}\n"
                        "------END USER NKEY SEED------\n")
        path.chmod(0o600)
        return path
