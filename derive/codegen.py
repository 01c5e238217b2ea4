"""The emit / write / build verbs of code generation.

- ``emit(model)`` (pure) returns an ``Emission``: the registry's CasADi Functions and the
  text of every generated file (``.casadi`` serializations, C, header, build file,
  example program, parameter table), each starting with the "generated, do not edit"
  header that carries the source key.  Deterministic: the same inputs give the same bytes.
- ``write(emission, directory)`` writes them atomically, manifest last.
- ``build(source_dir, cache_dir)`` compiles the C into a shared library, atomically,
  with its own manifest (binary key).
"""

from __future__ import annotations

import json
import os
import subprocess
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import jinja2

from . import keys
from .model import Model
from .registry import ARGUMENTS, REGISTRY, by_name
from .symbols import BLADE_PARAMETERS, GLOBAL_PARAMETERS

C_SOURCE = "autobal_model.c"
C_HEADER = "autobal_model.h"
LIBRARY = "libautobal_model.so"
MANIFEST = "manifest.json"
PARAMETERS = "parameters.json"
EXAMPLE_FUNCTION = "rhs"
DEFAULT_CFLAGS = ["-O2", "-fPIC"]

_env = jinja2.Environment(loader=jinja2.PackageLoader("autobal.derive", "templates"),
                          undefined=jinja2.StrictUndefined, keep_trailing_newline=True)


@dataclass(frozen=True)
class Emission:
    slug: str
    source_key: str
    inputs: dict
    functions: dict  # registry name -> casadi.Function
    files: dict  # file name -> bytes

    def manifest(self) -> dict:
        return {
            "kind": "autobal-sources",
            "source_key": self.source_key,
            "inputs": self.inputs,
            "slug": self.slug,
            "functions": [spec.name for spec in REGISTRY],
            "files": {name: keys.sha256_bytes(data) for name, data in sorted(self.files.items())},
        }


def casadi_file(name: str) -> str:
    return f"{name}.casadi"


def parameter_table(model: Model) -> list[dict]:
    doc = {n: (u, d) for n, u, d in GLOBAL_PARAMETERS}
    doc.update({n: (u, d) for n, u, d in BLADE_PARAMETERS})
    out = []
    for name in model.parameter_names:
        base = name if name in doc else name.rsplit("_", 1)[0]
        unit, text = doc[base]
        out.append({"name": name, "unit": unit, "doc": text if base == name else f"{text}, blade {name.rsplit('_', 1)[1]}"})
    return out


def _structure_text(st) -> str:
    lost = f", blades {list(st.missing)} lost" if st.missing else ""
    return f"{st.n_blades} blades x {st.n_modes} modes{lost}, {st.n_balls} balls, {st.form} form"


def emit(model: Model, bake: dict[str, float] | None = None, functions=None) -> Emission:
    """The generated files of ``model`` (and the Functions they come from)."""
    from . import emit as emit_sx

    st = model.structure
    inputs = keys.source_inputs(st.key(), bake)
    key = keys.key_of(inputs)
    header = keys.HEADER.format(key=key)
    fns = functions or emit_sx.functions(model, bake)
    files: dict[str, bytes] = {}
    for spec in REGISTRY:
        files[casadi_file(spec.name)] = f"# {header}\n{fns[spec.name].serialize()}\n".encode()
    cg = ca.CodeGenerator(C_SOURCE, {"with_header": False, "verbose": False})
    for spec in REGISTRY:
        cg.add(fns[spec.name])
    files[C_SOURCE] = f"/* {header} */\n{cg.dump()}".encode()
    sizes = emit_sx.model_sizes(model)
    ctx = dict(header=header, slug=st.slug(), structure_text=_structure_text(st), sizes=sizes,
               coordinates=[c.q.name for c in model.coordinates], parameters=parameter_table(model),
               registry=REGISTRY, arguments=ARGUMENTS, c_source=C_SOURCE, c_header=C_HEADER,
               library=LIBRARY, library_stem=LIBRARY[3:-3], cflags=" ".join(DEFAULT_CFLAGS + ["-Wall"]),
               fn=by_name(EXAMPLE_FUNCTION).name)
    for template, name in (("autobal_model.h.j2", C_HEADER), ("Makefile.j2", "Makefile"), ("example.c.j2", "example.c")):
        files[name] = _env.get_template(template).render(**ctx).encode()
    table = {"generated": header, "structure": st.key(), "sizes": sizes,
             "coordinates": ctx["coordinates"], "parameters": ctx["parameters"],
             "functions": [{"name": s.name, "inputs": list(s.inputs), "outputs": [o.name for o in s.outputs]}
                           for s in REGISTRY]}
    files[PARAMETERS] = (json.dumps(table, indent=1) + "\n").encode()
    return Emission(st.slug(), key, inputs, fns, files)


def write(emission: Emission, directory: Path, replace: bool = False) -> Path:
    """Write the emission into ``directory`` atomically (a temporary sibling, then a rename).

    With ``replace``, an existing directory is replaced (regenerating ``generated/``);
    otherwise a directory published meanwhile by another process is kept.
    """
    directory = Path(directory)
    with keys.staging_directory(directory) as tmp:
        for name, data in emission.files.items():
            (tmp / name).write_bytes(data)
        (tmp / MANIFEST).write_text(json.dumps(emission.manifest(), indent=1, sort_keys=True) + "\n")
        os.chmod(tmp, 0o755)
        return (keys.replace_directory if replace else keys.publish_directory)(tmp, directory)


class BuildError(RuntimeError):
    """The C compiler failed (message holds its stderr); ``crashed`` when it died of a signal
    or could not write its output (an environment failure, not a compile error)."""

    def __init__(self, message: str, crashed: bool = False):
        super().__init__(message)
        self.crashed = crashed


def build(source_dir: Path, out_dir: Path, source_key: str, cc: str = "gcc", flags=None,
          c_source: bytes | None = None) -> Path:
    """Compile ``source_dir``'s C (or the bytes ``c_source``, already verified by the caller)
    into ``out_dir/libautobal_model.so``, atomically.

    The C is copied into the private staging directory and compiled from there, so the
    library is built from exactly the bytes whose hash enters its binary key.
    Returns ``out_dir``.  Raises ``BuildError`` when the compiler fails.
    """
    flags = list(DEFAULT_CFLAGS if flags is None else flags)
    out_dir = Path(out_dir)
    c_bytes = keys.read_regular(Path(source_dir) / C_SOURCE) if c_source is None else bytes(c_source)
    with keys.staging_directory(out_dir) as tmp:
        lib, c_copy = tmp / LIBRARY, tmp / C_SOURCE
        c_copy.write_bytes(c_bytes)
        cmd = [cc, *flags, "-shared", "-o", str(lib), str(c_copy), "-lm"]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        c_copy.unlink()
        if proc.returncode != 0:
            crashed = proc.returncode < 0 or "No space left on device" in proc.stderr
            raise BuildError(f"{cc} failed ({proc.returncode}): {proc.stderr.strip()[:2000]}", crashed)
        inputs = keys.binary_inputs(source_key, cc, flags, keys.sha256_bytes(c_bytes))
        manifest = {"kind": "autobal-binary", "binary_key": keys.key_of(inputs), "inputs": inputs,
                    "files": {LIBRARY: keys.sha256_file(lib)}}
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
        os.chmod(tmp, 0o755)
        return keys.publish_directory(tmp, out_dir)
