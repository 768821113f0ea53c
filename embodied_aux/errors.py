"""User-facing errors: the CLI prints these as one line and exits non-zero, no traceback."""
from __future__ import annotations

import difflib
import re
from typing import Any, Iterable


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


def did_you_mean(given: str, accepted: Iterable[str]) -> str:
    """``"; did you mean X?"`` for the accepted name closest to ``given`` (difflib), or ``""``.

    >>> did_you_mean("imitaton", ["imitation", "inv_dyn"]), did_you_mean("zzz", ["imitation"])
    ('; did you mean imitation?', '')
    """
    names = [str(a) for a in accepted]
    match = difflib.get_close_matches(str(given), names, n=1, cutoff=0.5)
    if not match:  # a typo of the part after the last dot (--trainer.max_step): compare those
        tail = str(given).rsplit(".", 1)
        if len(tail) == 2:
            same_head = [n for n in names if n.startswith(tail[0] + ".")]
            match = difflib.get_close_matches(str(given), same_head, n=1, cutoff=0.5)
    return f"; did you mean {match[0]}?" if match else ""


def option_error_line(message: str, prog: str, options: Iterable[str] = ()) -> str:
    """One line from a jsonargparse error: the option, the value it got and what it accepts, with
    the closest accepted option (``options``: the parser's) or value when the given one is unknown.

    >>> option_error_line('Parser key "loss":\\n  Expected a typing.Literal[\\'a\\', \\'b\\']. Got value: c', "x fit")
    "--loss: 'c' is not accepted (expected one of: a, b)"
    >>> option_error_line('Parser key "loss":\\n  Expected a typing.Literal[\\'imitation\\', \\'inv_dyn\\']. Got value: imitaton', "x fit")
    "--loss: 'imitaton' is not accepted (expected one of: imitation, inv_dyn; did you mean imitation?)"
    >>> option_error_line("unrecognized arguments: --max_frame=3", "x probe", ["--max_frames", "--seed"])
    "unknown option(s) --max_frame=3; did you mean --max_frames? (see 'x probe --help')"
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
            first = m2.group(1).split()[0].split("=", 1)[0]
            hint = did_you_mean(first, [o for o in options if o.startswith("--")]) if first.startswith("--") else ""
            return f"unknown option(s) {m2.group(1)}{hint} (see '{prog} --help')"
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
    choices: list[str] = []
    for kind in re.findall(r"Expected a (.*?)(?:\. Got value| - | Given value|$)", rest):
        lit = re.fullmatch(r"(?:typing\.)?Literal\[(.*)\]", kind.strip())
        if lit:
            names = [v.strip().strip("'\"") for v in lit.group(1).split(",")]
            choices += names
            expected.append("one of: " + ", ".join(names))
            continue
        cls = re.fullmatch(r"<class '(?:[\w.]*\.)?(\w+)'>", kind.strip())
        expected.append(cls.group(1) if cls else kind.strip())
    expected = [("null" if e == "NoneType" else e) for e in expected]
    if got is None:
        reason = re.sub(r"\s+", " ", rest).strip() or "invalid value"
        return f"--{key}: {reason}"
    value = got.group(1).strip()
    hint = did_you_mean(value, choices) if choices else ""
    accepted = f" (expected {' or '.join(dict.fromkeys(expected))}{hint})" if expected else ""
    return f"--{key}: {value!r} is not accepted{accepted}"


class OneLineOptionErrors:
    """Mixin for jsonargparse parsers: a bad option raises `OptionError` (one line) instead of
    printing the whole usage and exiting. Parsers that jsonargparse runs internally with
    ``exit_on_error=False`` keep raising its ``ArgumentError``."""

    def error(self, message: str, ex: Exception | None = None) -> Any:
        if not getattr(self, "exit_on_error", True):
            return super().error(message, ex)  # type: ignore[misc]
        options = [a.option_strings[0] for a in getattr(self, "_actions", ()) if getattr(a, "option_strings", None)]  # canonical spellings
        raise OptionError(option_error_line(message, getattr(self, "prog", "embodied-aux").replace(" [options]", ""), options)) from None
