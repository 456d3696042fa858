"""Every command-line tool's --help explains each option and shows its default: the
parser each console script builds is caught as it parses (nothing runs) and read."""

from __future__ import annotations

import argparse
import importlib
import re
from pathlib import Path

import pytest

from sdv_base.cli import HelpFormatter

ROOT = Path(__file__).resolve().parents[1]
CLIS = re.findall(r'"(sdv-[\w-]+) = ([\w.]+):(\w+)"', (ROOT / "setup.py").read_text())


class _Parsed(Exception):
    pass


def parser_of(module: str, func: str, monkeypatch) -> argparse.ArgumentParser:
    def catch(self, args=None, namespace=None):
        raise _Parsed(self)

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", catch)
    monkeypatch.setattr(argparse.ArgumentParser, "parse_known_args", catch)
    with pytest.raises(_Parsed) as got:
        getattr(importlib.import_module(module), func)([])
    return got.value.args[0]


def _options(p: argparse.ArgumentParser):
    for a in p._actions:
        if isinstance(a, argparse._HelpAction):
            continue
        if isinstance(a, argparse._SubParsersAction):
            yield p, a
            for sub in a.choices.values():
                yield from _options(sub)
            continue
        yield p, a


def test_there_are_clis():
    assert len(CLIS) >= 30


@pytest.mark.parametrize("name,module,func", CLIS, ids=[c[0] for c in CLIS])
def test_every_option_has_help_and_its_default_is_shown(name, module, func, monkeypatch):
    p = parser_of(module, func, monkeypatch)
    assert p.formatter_class is HelpFormatter, name
    missing = [a.option_strings[0] if a.option_strings else a.dest for _, a in _options(p) if not a.help]
    assert not missing, f"{name}: options without help: {missing}"
    text = p.format_help()
    for _, a in _options(p):
        shown = a.default not in (None, False, [], argparse.SUPPRESS)
        if a.option_strings and shown and isinstance(a.default, int | float | str):
            squeezed = "".join(text.split())  # argparse wraps long defaults (paths) anywhere
            shown_default = "(default:" + "".join(str(a.default).split()) in squeezed
            assert "default" in (a.help or "") or shown_default, (name, a.dest)
