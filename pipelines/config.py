"""The typed configuration: one frozen dataclass per stage under a root `Config`.

Layers, later ones winning: the dataclass defaults (the paper's setup) < a preset
(`pipelines/presets/NAME.toml`) < `--config FILE.toml` files < `--set section.key=value`
overrides. Every layer is checked against the schema on its own, so an error names where the bad
key came from. Unknown keys, wrong types and bad values are `ConfigError`s that name the key, the
allowed keys (closest match first) or the expected type.
"""

from __future__ import annotations

import dataclasses
import difflib
import tomllib
import types
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w

from datagen.config import DatagenConfig
from datagen.layouts_config import LayoutsConfig
from datagen.objects_config import ObjectsConfig
from maskrg.config import MaskRGConfig
from maskrg.eval_config import MaskRGEvalConfig
from pipelines.errors import ConfigError
from pushdqn.config import PushDQNConfig
from pushdqn.eval_config import PushDQNEvalConfig

PRESET_DIR = Path(__file__).parent / "presets"
DEFAULT_PRESET = "paper"


@dataclass(frozen=True)
class Config:
    """Root config: global keys plus one section per stage family."""

    seed: int = field(
        default=0, metadata={"help": "master seed; scene i uses SeedSequence([seed, i, attempt])"}
    )
    run_root: str = field(default="data/runs", metadata={"help": "where stage outputs live"})
    cache_root: str = field(default="data/cache", metadata={"help": "content-addressed caches"})
    objects: ObjectsConfig = field(default_factory=ObjectsConfig)
    datagen: DatagenConfig = field(default_factory=DatagenConfig)
    layouts: LayoutsConfig = field(default_factory=LayoutsConfig)
    maskrg: MaskRGConfig = field(default_factory=MaskRGConfig)
    maskrg_eval: MaskRGEvalConfig = field(default_factory=MaskRGEvalConfig)
    pushdqn: PushDQNConfig = field(default_factory=PushDQNConfig)
    pushdqn_eval: PushDQNEvalConfig = field(default_factory=PushDQNEvalConfig)


# --------------------------------------------------------------------------- conversion


def to_plain(value: Any) -> Any:
    """A config (or part of one) as plain JSON/TOML data: dicts, lists, scalars."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (tuple, list)):
        return [to_plain(v) for v in value]
    return value


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_type_name(args[0])}"
        return f"a list of {len(args)} values ({', '.join(_type_name(a) for a in args)})"
    return getattr(tp, "__name__", str(tp))


def _convert(value: Any, tp: Any, key: str) -> Any:
    """Check `value` against the annotation `tp`, converting where it is lossless (int -> float,
    list -> tuple). Raises ConfigError naming the key and the expected type."""

    def fail() -> typing.NoReturn:
        raise ConfigError(
            f"config key '{key}' expects {_type_name(tp)}, got {value!r} ({type(value).__name__})."
        )

    origin = typing.get_origin(tp)
    if origin is typing.Literal:
        if value not in typing.get_args(tp):
            fail()
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            fail()
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], key) for v in value)
        if len(value) != len(args):
            fail()
        return tuple(_convert(v, a, key) for v, a in zip(value, args, strict=True))
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(tp):
            try:
                return _convert(value, arg, key)
            except ConfigError:
                continue
        fail()
    if tp is bool:
        if not isinstance(value, bool):
            fail()
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            fail()
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            fail()
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            fail()
        return value
    raise TypeError(f"unsupported config annotation {tp!r} for '{key}'")


def _closest_first(name: str, allowed: Iterable[str]) -> list[str]:
    allowed = list(allowed)
    close = difflib.get_close_matches(name, allowed, n=len(allowed), cutoff=0.0)
    return close


def _unknown_key(key: str, name: str, allowed: Iterable[str], source: str) -> ConfigError:
    ranked = _closest_first(name, allowed)
    prefix = key[: len(key) - len(name)]
    hint = (
        f" Did you mean '{prefix}{ranked[0]}'?"
        if ranked and difflib.SequenceMatcher(None, name, ranked[0]).ratio() >= 0.6
        else ""
    )
    return ConfigError(
        f"unknown config key '{key}' in {source}.{hint} Allowed keys here: {', '.join(ranked)}."
    )


def _check_layer(schema: type, data: Mapping[str, Any], source: str, prefix: str = "") -> dict:
    """Validate one layer (a partial nested dict) against a dataclass schema; return it converted."""
    hints = typing.get_type_hints(schema)
    fields = {f.name: f for f in dataclasses.fields(schema)}
    out: dict[str, Any] = {}
    for name, value in data.items():
        key = f"{prefix}{name}"
        if name not in fields:
            raise _unknown_key(key, name, fields, source)
        if chosen_by := fields[name].metadata.get("chosen_by"):
            raise ConfigError(f"config key '{key}' in {source} is not a setting: {chosen_by}")
        tp = hints[name]
        if dataclasses.is_dataclass(tp):
            if not isinstance(value, Mapping):
                raise ConfigError(
                    f"config key '{key}' is a section ([{key}]), got {value!r} in {source}."
                )
            out[name] = _check_layer(tp, value, source, prefix=f"{key}.")
        else:
            try:
                out[name] = _convert(value, tp, key)
            except ConfigError as exc:
                raise ConfigError(f"{exc} (in {source})") from None
    return out


def _merge(base: dict, layer: Mapping[str, Any]) -> dict:
    merged = dict(base)
    for name, value in layer.items():
        if isinstance(value, Mapping) and isinstance(merged.get(name), Mapping):
            merged[name] = _merge(merged[name], value)
        else:
            merged[name] = value
    return merged


def _build(schema: type, data: Mapping[str, Any], prefix: str = "") -> Any:
    hints = typing.get_type_hints(schema)
    kwargs = {}
    for f in dataclasses.fields(schema):
        if f.name not in data:
            continue
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            kwargs[f.name] = _build(tp, data[f.name], prefix=f"{prefix}{f.name}.")
        else:
            kwargs[f.name] = data[f.name]
    try:
        return schema(**kwargs)
    except ValueError as exc:
        section = prefix.rstrip(".") or "global"
        raise ConfigError(f"invalid value in [{section}]: {exc}") from None


# --------------------------------------------------------------------------- layers


def _field_type(schema: type, dotted: str, source: str) -> Any:
    """The annotation of a dotted key (`datagen.scenes`, `seed`); ConfigError if unknown."""
    tp: Any = schema
    parts = dotted.split(".")
    for i, name in enumerate(parts):
        if not dataclasses.is_dataclass(tp):
            raise ConfigError(
                f"config key '{dotted}' in {source}: '{'.'.join(parts[:i])}' is not a section."
            )
        fields = {f.name for f in dataclasses.fields(tp)}
        if name not in fields:
            raise _unknown_key(dotted, name, fields, source)
        tp = typing.get_type_hints(tp)[name]
    return tp


def parse_override(schema: type, text: str) -> dict:
    """`section.key=value` -> a nested one-key layer. The value is read as a TOML value
    (`3`, `0.5`, `true`, `[0.8, 0.1, 0.1]`); string fields take the text as it is."""
    source = f"--set {text}"
    if "=" not in text:
        raise ConfigError(
            f"bad override '{text}': expected section.key=value (e.g. datagen.scenes=200)."
        )
    dotted, raw = (s.strip() for s in text.split("=", 1))
    if dotted.startswith("global."):
        dotted = dotted.removeprefix("global.")
    tp = _field_type(schema, dotted, source)
    if dataclasses.is_dataclass(tp):
        raise ConfigError(
            f"'{dotted}' is a section; set one of its keys, e.g. {dotted}.<key>=value."
        )
    if tp is str or (
        typing.get_origin(tp) is typing.Literal
        and all(isinstance(a, str) for a in typing.get_args(tp))
    ):
        value: Any = raw[1:-1] if len(raw) >= 2 and raw[0] == raw[-1] and raw[0] in "'\"" else raw
    else:
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            raise ConfigError(
                f"config key '{dotted}' expects {_type_name(tp)}, got {raw!r} (in {source})."
            ) from None
    layer: dict[str, Any] = {}
    node = layer
    parts = dotted.split(".")
    for name in parts[:-1]:
        node = node.setdefault(name, {})
    node[parts[-1]] = value
    return _check_layer(schema, layer, source)


def available_presets(preset_dir: Path = PRESET_DIR) -> list[str]:
    return sorted(p.stem for p in preset_dir.glob("*.toml"))


def _read_toml(path: Path, what: str) -> dict:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{what} '{path}' does not exist.") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{what} '{path}' is not valid TOML: {exc}") from None


def load_config(
    preset: str = DEFAULT_PRESET,
    files: Iterable[str | Path] = (),
    overrides: Iterable[str] = (),
    schema: type = Config,
    preset_dir: Path = PRESET_DIR,
) -> Any:
    """Resolve defaults < preset < files < overrides into a frozen config of type `schema`."""
    if preset not in available_presets(preset_dir):
        ranked = _closest_first(preset, available_presets(preset_dir))
        raise ConfigError(f"unknown preset '{preset}'. Available presets: {', '.join(ranked)}.")
    layers = [
        _check_layer(
            schema, _read_toml(preset_dir / f"{preset}.toml", "preset"), f"preset '{preset}'"
        )
    ]
    for path in files:
        layers.append(
            _check_layer(schema, _read_toml(Path(path), "config file"), f"config file '{path}'")
        )
    for text in overrides:
        layers.append(parse_override(schema, text))
    merged: dict = {}
    for layer in layers:
        merged = _merge(merged, layer)
    config = _build(schema, merged)
    if isinstance(config, Config):
        # `pipelines run objects` alone decomposes the dataset's set; the stage graph hands every
        # other consumer's `objects` run its own set (pipelines.stages).
        objects = dataclasses.replace(config.objects, set=config.datagen.objects)
        config = dataclasses.replace(config, objects=objects)
    return config


# --------------------------------------------------------------------------- printing


def to_toml(config: Any, keys: Iterable[str] | None = None) -> str:
    """The config (or the named top-level keys of it) as commented TOML, loadable by `--config`.
    Nested sections (e.g. [maskrg.model]) follow their parent's keys."""
    fields = [f for f in dataclasses.fields(config) if keys is None or f.name in set(keys)]
    lines: list[str] = []

    def emit(obj: Any, fs: list[dataclasses.Field], prefix: str) -> None:
        scalars = [
            f
            for f in fs
            if not dataclasses.is_dataclass(getattr(obj, f.name)) and "chosen_by" not in f.metadata
        ]
        for f in scalars:
            if help_text := f.metadata.get("help"):
                lines.append(f"# {help_text}")
            lines.append(tomli_w.dumps({f.name: to_plain(getattr(obj, f.name))}).strip())
        for f in fs:
            section = getattr(obj, f.name)
            if dataclasses.is_dataclass(section):
                lines.append(f"\n[{prefix}{f.name}]")
                emit(section, list(dataclasses.fields(section)), f"{prefix}{f.name}.")

    emit(config, fields, "")
    return "\n".join(lines).strip() + "\n"
