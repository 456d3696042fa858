"""sdv-keystore: the operator's signing key for authenticated instructions.

    sdv-keystore create keys/      # operator.key (0600) and operator.pub
    sdv-keystore show keys/        # the key id an encoder in authenticated mode announces

The Fast DDS in the PyPI wheels has no DDS-Security plugins, so there is no SROS2
keystore to make here (README, Hardening). What this makes instead: an Ed25519 key pair.
`sdv-say --key keys/` signs with operator.key; the instruction_encoder started with
`operator_public_key:=keys/operator.pub` (or `sdv-graph --operator-key keys/`) takes only
instructions that verify against it. Keep operator.key on the operator's machine only.
"""

from __future__ import annotations

import argparse
import os
import sys

from sdv_base.cli import HelpFormatter, one_line_errors

from .authentication import PUBLIC_NAME, AuthenticationError, generate_keypair, key_id, load_public_key


@one_line_errors("sdv-keystore")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-keystore", description=__doc__, formatter_class=HelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True, help="what to do")
    c = sub.add_parser("create", help="make a new operator key pair in a folder")
    c.add_argument("dir", help="the folder that receives operator.key and operator.pub")
    c.add_argument("--force", action="store_true", help="replace a key already there")
    s = sub.add_parser("show", help="print the key id of a public key (operator.pub or its folder)")
    s.add_argument("path", help="operator.pub, or the folder holding it")
    a = ap.parse_args(argv)
    try:
        if a.cmd == "create":
            priv, pub = generate_keypair(a.dir, overwrite=a.force)
            print(f"operator key {key_id(load_public_key(pub))}: {priv} (private, mode 0600), {pub} (public)")
            print(f"start the encoder with operator_public_key:={pub}, and say with: sdv-say --key {priv} ...")
        else:
            path = os.path.join(a.path, PUBLIC_NAME) if os.path.isdir(a.path) else a.path
            print(f"{key_id(load_public_key(path))}  {path}")
    except (AuthenticationError, FileExistsError, OSError) as exc:
        print(f"sdv-keystore: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
