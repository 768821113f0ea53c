"""User-facing errors: the CLI prints these as one line and exits non-zero, no traceback."""
from __future__ import annotations

import re
from typing import Any


class UserError(Exception):
    """A mistake in the user's input (an option, a file, a field): reported in one line.

    The message names the file, field or option and what was expected.
    """


class DataError(UserError, ValueError):
    """A shard or sample does not match the trajectory format; the message names shard and key."""


class OptionError(UserError, ValueError):
    """An option has a bad value; the message names the option and quotes the value."""


class NonFiniteLossError(UserError):
    """Training met a NaN or infinite loss and stopped (`embodied_aux.callbacks.stop_if_not_finite`).

    Reported in one line naming the step; ``fit`` records the run as ``failed`` and keeps its
    folder (its earlier checkpoints are finite: the step that diverged never updated a weight).
    """


def one_line(exc: BaseException) -> str:
    """The one line the CLI prints for a user error raised anywhere, loader workers included.

    A `DataLoader` worker's exception reaches the main process re-raised as the same type with the
    message "Caught DataError in DataLoader worker process 0.\\nOriginal Traceback ...: MESSAGE";
    the original message is the last line of that traceback.
    """
    text = str(exc).strip()
    if text.startswith("Caught ") and "\nOriginal Traceback" in text:
        last = text.splitlines()[-1]
        name = type(exc).__name__
        for prefix in (f"{type(exc).__module__}.{name}: ", f"{name}: "):
            if last.startswith(prefix):
                return last[len(prefix):]
        return last
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return " ".join(lines) if lines else type(exc).__name__


def option_error_line(message: str, prog: str) -> str:
    """One line from a jsonargparse error: the option, the value it got and what it accepts.

    >>> option_error_line('Parser key "loss":\\n  Expected a typing.Literal[\\'a\\', \\'b\\']. Got value: c', "x fit")
    "--loss: 'c' is not accepted (expected one of: a, b)"
    >>> option_error_line('Parser key "trainer.max_steps":\\n  Expected a <class \\'int\\'>. Got value: abc', "x fit")
    "--trainer.max_steps: 'abc' is not accepted (expected int)"
    >>> option_error_line('Parser key "evaluate": Errors: - Problem with given class_path \\'m.Spec\\': Parser key "mode": '
    ...                   "Expected a typing.Literal['a', 'b']. Got value: c - Expected a <class 'NoneType'>", "x study")
    "--evaluate.mode: 'c' is not accepted (expected one of: a, b)"
    """
    prog = re.sub(r"^\S*(?:__main__\.py|embodied-aux|embodied_aux)(?=\s|$)", "embodied-aux", prog.strip()) or "embodied-aux"
    text = " ".join(line.strip() for line in str(message).strip().splitlines() if line.strip())
    m = re.match(r'Parser key "([^"]+)":\s*(.*)', text)
    if m is None:
        m2 = re.match(r"unrecognized arguments: (.*)", text)
        if m2:
            return f"unknown option(s) {m2.group(1)} (see '{prog} --help')"
        m3 = re.match(r'(?:Key "([^"]+)" is required|the following arguments are required: (.*))', text)
        if m3:
            names = [n.strip().split(".", 1)[-1] if n.strip().startswith(("fit.", "validate.", "test.")) else n.strip()
                     for n in (m3.group(1) or m3.group(2)).split(",")]
            return f"{', '.join('--' + n.lstrip('-') for n in names)} is required (see '{prog} --help')"
        return f"{text} (see '{prog} --help')"
    key, rest = m.group(1), m.group(2)
    cls_path = re.search(r"Problem with given class_path '([^']*)': (.*?)(?: - |$)", rest)
    if cls_path:
        inner = re.match(r'Parser key "([^"]+)":\s*(.*)', cls_path.group(2).strip())
        if inner:  # a key of an optional section (``evaluate: {mode: ...}``): name it in full
            return option_error_line(f'Parser key "{key}.{inner.group(1)}": {inner.group(2)}', prog)
        return f"--{key}: class_path {cls_path.group(1)!r}: {cls_path.group(2).strip()}"
    got = re.search(r"(?:Got value|Given value): (.*?)(?: - |$)", rest)
    expected: list[str] = []
    for kind in re.findall(r"Expected a (.*?)(?:\. Got value| - | Given value|$)", rest):
        lit = re.fullmatch(r"(?:typing\.)?Literal\[(.*)\]", kind.strip())
        if lit:
            expected.append("one of: " + ", ".join(v.strip().strip("'\"") for v in lit.group(1).split(",")))
            continue
        cls = re.fullmatch(r"<class '(?:[\w.]*\.)?(\w+)'>", kind.strip())
        expected.append(cls.group(1) if cls else kind.strip())
    expected = [("null" if e == "NoneType" else e) for e in expected]
    if got is None:
        reason = re.sub(r"\s+", " ", rest).strip() or "invalid value"
        return f"--{key}: {reason}"
    value = got.group(1).strip()
    accepted = f" (expected {' or '.join(dict.fromkeys(expected))})" if expected else ""
    return f"--{key}: {value!r} is not accepted{accepted}"


class OneLineOptionErrors:
    """Mixin for jsonargparse parsers: a bad option raises `OptionError` (one line) instead of
    printing the whole usage and exiting. Parsers that jsonargparse runs internally with
    ``exit_on_error=False`` keep raising its ``ArgumentError``."""

    def error(self, message: str, ex: Exception | None = None) -> Any:
        if not getattr(self, "exit_on_error", True):
            return super().error(message, ex)  # type: ignore[misc]
        raise OptionError(option_error_line(message, getattr(self, "prog", "embodied-aux").replace(" [options]", ""))) from None
