"""An independent decoder for the CPM tests: pycrate's own compile of the same ASN.1 modules.

pycrate 0.8.1 stops on unions of inner-subtype constraints ("invalid value reference for
SEQUENCE OF" / "for SEQUENCE"): ``ConstraintWrappedCpmContainers`` in CPM-PDU-Descriptions
(``((WITH COMPONENT (WITH COMPONENTS {..., containerId (ALL EXCEPT 1)})) | (...))``), and in
ETSI-ITS-CDD ``EventZone`` (same form) and ``MapPosition`` (``((WITH COMPONENTS {...}) |
(WITH COMPONENTS {...}))``). Inner-subtype constraints are not PER-visible (X.691), so dropping
these three from pycrate's copy of the text leaves every encoding unchanged.

It then fails (verification and code generation alike) on ETSI-ITS-CDD ``PolygonalShape``:
``polygon SequenceOfCartesianPosition3d (SIZE(3..16,...))`` on a ``SIZE(1..16, ...)`` type;
intersecting two extensible SIZE sets raises ``TypeError: '<' not supported between instances of
'ASN1RangeInt' and 'int'`` in ``setobj.ASN1Set._init``. pycrate's copy spells the component as
``SEQUENCE SIZE(3..16,...) OF CartesianPosition3d``, the effective constraint X.691 gives the
original (the outermost extensible constraint), so the encoding is again unchanged. The generated Python module is cached by module hash (compiling takes seconds).
"""

from __future__ import annotations

import hashlib
import os
import importlib.util
import re
import sys

from rspu.v2x.spec import cache_dir, module_paths

_ONE = r"\((?:WITH COMPONENT \()?WITH COMPONENTS \{[^}]*\}\)\)?"
_INNER = re.compile(r"\(" + _ONE + r"\s*\|\s*" + _ONE + r"\)")


_POLYGON = re.compile(r"SequenceOfCartesianPosition3d\s*\(SIZE\(3\.\.16,\s*\.\.\.\)\)")


def texts() -> list[str]:
    out = []
    for p in module_paths():
        t = _INNER.sub("", p.read_text())
        out.append(_POLYGON.sub("SEQUENCE SIZE(3..16,...) OF CartesianPosition3d", t))
    return out


def load():
    """The generated pycrate module (``mod.CPM_PDU_Descriptions.CollectivePerceptionMessage``)."""
    import pycrate_asn1c

    src = texts()
    key = hashlib.sha256(("pycrate " + getattr(pycrate_asn1c, "__version__", "?") + "\0"
                          + "\0".join(src)).encode()).hexdigest()[:24]
    path = cache_dir() / f"cpm_pycrate_{key}.py"
    if not path.exists():
        from pycrate_asn1c.asnproc import PycrateGenerator, compile_text, generate_modules

        path.parent.mkdir(parents=True, exist_ok=True)
        compile_text(src)
        tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.py")  # two test workers at once
        generate_modules(PycrateGenerator, str(tmp))
        tmp.replace(path)
    name = f"_cpm_pycrate_{key}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod
