"""``FIELD=VALUE`` overrides of a settings dataclass, as ``predict --set`` and the benchmarks take them."""

from __future__ import annotations

import dataclasses

from ..errors import InputError

__all__ = ["config_overrides"]


def config_overrides(items: list[str], config, flag: str = "--set") -> dict:
    """``["plane_extent=1.25", "segment_planes=false"]`` -> ``{field: value}`` for the dataclass ``config``, each
    value typed like the field's current one (``true``/``false`` for flags; ``none`` turns an optional field off;
    a field whose default is None takes an int, a float or a word).

    Raises:
        InputError: an item that is not ``FIELD=VALUE``, names no field of ``config``, or whose value does not parse;
            or values the dataclass itself refuses (its ``__post_init__`` range checks).
    """
    out = {}
    names = {f.name for f in dataclasses.fields(config)}
    kind = type(config).__name__
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or name not in names:
            raise InputError(f"{flag} {item}: expected FIELD=VALUE with a {kind} field")
        current = getattr(config, name)
        text = value.strip().lower()
        try:
            if text == "none":  # an optional field turned off (e.g. plane_hull_margin=none)
                out[name] = None
            elif isinstance(current, bool):
                if text not in ("1", "0", "true", "false", "yes", "no"):
                    raise ValueError(value)
                out[name] = text in ("1", "true", "yes")
            elif current is None:  # unset by default (height, fusion_precision): an int, a float or a word
                out[name] = _number_or_word(value)
            elif isinstance(current, int):
                out[name] = int(value)
            elif isinstance(current, float):
                out[name] = float(value)
            else:
                out[name] = value
        except ValueError:
            raise InputError(f"{flag} {item}: {name} takes a {type(current).__name__}, not {value!r}") from None
    try:
        dataclasses.replace(config, **out)  # before any work is done with them
    except ValueError as e:
        raise InputError(f"{flag}: {e}") from None
    return out


def _number_or_word(value: str):
    for kind in (int, float):
        try:
            return kind(value)
        except ValueError:
            pass
    return value
