"""Every name a package face exports in ``__all__`` is fully annotated: each parameter of a
public function, of a public class's constructor and public methods, and each return
(properties included).  The public API is what a user reads in the reference and in their
editor, so its types are part of its documentation."""

import importlib
import inspect

import pytest

FACES = (
    "vctg_theory",
    "vctg_theory.fit",
    "vctg_sim",
    "vctg_sim.storage",
    "vctg_sim.packing",
    "vctg_sim.observables",
    "vctg_sim.mechanics",
    "vctg_sim.ensemble",
    "vctg_sim.formats",
    "vctg_sim.scene",
)
#: methods every class inherits a meaning for; their signature is Python's, not ours
INHERITED_MEANING = {"__repr__", "__str__", "__eq__", "__hash__", "__post_init__"}


def _own_callables(cls):
    """Public methods and properties defined by ``cls`` itself (not by object or Enum)."""
    for name, member in vars(cls).items():
        if name.startswith("_") and name != "__init__":
            continue
        if name in INHERITED_MEANING:
            continue
        if isinstance(member, property):
            yield f"{cls.__name__}.{name}", member.fget, True
        elif isinstance(member, (staticmethod, classmethod)):
            yield f"{cls.__name__}.{name}", member.__func__, False
        elif inspect.isfunction(member):
            # Python puts some functions of its own into a class's namespace (a Protocol's
            # ``__init__`` is typing's ``_no_init_or_replace_init(*args, **kwargs)``): their
            # signature is Python's, not ours
            if not (member.__module__ or "").startswith(("vctg_sim", "vctg_theory")):
                continue
            yield f"{cls.__name__}.{name}", member, False


def _missing(label, func, is_property):
    """Unannotated parameters and return of ``func``, as ``label(param)`` strings."""
    try:
        sig = inspect.signature(func)
    except (TypeError, ValueError):
        return []
    out = []
    params = list(sig.parameters.values())
    for i, p in enumerate(params):
        if i == 0 and p.name in ("self", "cls"):
            continue
        if p.annotation is inspect.Parameter.empty:
            out.append(f"{label}({p.name})")
    init = label.endswith(".__init__")
    if not init and sig.return_annotation is inspect.Signature.empty:
        out.append(f"{label} -> ?")
    return out


def public_api_gaps():
    """``(face, [gap, ...])`` for every package face."""
    seen = set()
    report = []
    for face in FACES:
        mod = importlib.import_module(face)
        gaps = []
        for name in mod.__all__:
            obj = getattr(mod, name)
            if id(obj) in seen:
                continue
            seen.add(id(obj))
            if inspect.isclass(obj):
                if obj.__module__.split(".")[0] not in ("vctg_sim", "vctg_theory"):
                    continue
                for label, func, is_prop in _own_callables(obj):
                    gaps += _missing(label, func, is_prop)
            elif inspect.isfunction(obj):
                gaps += _missing(name, obj, False)
        report.append((face, gaps))
    return report


@pytest.mark.parametrize("face", FACES)
def test_public_api_is_annotated(face):
    gaps = dict(public_api_gaps())[face]
    assert not gaps, f"{len(gaps)} unannotated in {face}: " + ", ".join(gaps[:40])


if __name__ == "__main__":
    total = 0
    for face, gaps in public_api_gaps():
        total += len(gaps)
        print(f"{face}: {len(gaps)}")
    print("total", total)
