"""Warnings reach the terminal as one 'warning: MESSAGE' line each, once per distinct message, and a worker process
seeded with the driver's messages prints only new ones."""

from __future__ import annotations

import warnings

from frontend_eval import warning_lines


def test_each_message_is_printed_once_and_the_seed_is_not_printed(capsys, monkeypatch):
    monkeypatch.setattr(warnings, "showwarning", warnings.showwarning)  # restored after the test
    warning_lines.show_warnings_once({"seen by the driver"})
    with warnings.catch_warnings():
        warnings.simplefilter("always")  # every call reaches showwarning: the once-only rule is the module's
        for text in ("seen by the driver", "new", "new", "other"):
            warnings.warn(text, UserWarning, stacklevel=1)
    assert capsys.readouterr().err.splitlines() == ["warning: new", "warning: other"]
    assert warning_lines.warnings_shown() == {"seen by the driver", "new", "other"}


def test_not_installed_means_none(monkeypatch):
    monkeypatch.setattr(warning_lines, "_WARNED", None)
    assert warning_lines.warnings_shown() is None
