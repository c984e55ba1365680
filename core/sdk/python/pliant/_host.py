"""What the `python` plugin calls (pliant's side of a Python stage; not for stage authors)."""

import importlib.util
import os
import sys
import traceback

from . import messages
from .stage import Inputs, Outputs, Tick

_modules = {}


def load_class(path, class_name):
    """The class `class_name` of the file at `path`, imported again when the file changed."""
    full = os.path.abspath(path)
    try:
        st = os.stat(full)
    except OSError as e:
        raise FileNotFoundError(f"the stage module {path} cannot be read: {e.strerror}") from None
    key = (full, st.st_mtime_ns, st.st_size)
    module = _modules.get(key)
    if module is None:
        name = f"pliant_stage_{abs(hash(key))}"
        spec = importlib.util.spec_from_file_location(name, full)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
        _modules[key] = module
    cls = getattr(module, class_name, None)
    if cls is None:
        names = [n for n, v in vars(module).items() if isinstance(v, type) and hasattr(v, "step") and v.__module__ == module.__name__]
        raise LookupError(f"{path} has no class `{class_name}`; its stage classes: {', '.join(names) or 'none'}")
    return cls


def _port_list(cls, which):
    ports = getattr(cls, which, {})
    out = []
    for name, kind in ports.items():
        type_id = getattr(kind, "TYPE_ID", None)
        if messages.BY_TYPE_ID.get(type_id) is not kind:
            raise TypeError(f"{cls.__name__}.{which}[{name!r}] is {kind!r}, not a message of pliant.messages")
        out.append((name, type_id))
    return out


def ports(path, class_name):
    """([(name, type_id)] inputs, [(name, type_id)] outputs) of the class."""
    cls = load_class(path, class_name)
    return _port_list(cls, "inputs"), _port_list(cls, "outputs")


class Host:
    """One stage: its object and port types, in declaration order."""

    def __init__(self, path, class_name, config, context):
        self._make(load_class(path, class_name), config, context)

    @classmethod
    def of_class(cls_, cls, config, context):
        """A host of class `cls` itself (pliant.testing)."""
        host = cls_.__new__(cls_)
        host._make(cls, config, context)
        return host

    def _make(self, cls, config, context):
        self.inputs = [(n, messages.BY_TYPE_ID[t]) for n, t in _port_list(cls, "inputs")]
        self.outputs = [(n, messages.BY_TYPE_ID[t]) for n, t in _port_list(cls, "outputs")]
        self.output_types = dict(self.outputs)
        self.stage = cls(config, context)

    def start(self, seq, stamp_ns, period_ns, simulated):
        self.stage.start(Tick(seq, stamp_ns, period_ns, simulated))

    def stop(self, seq, stamp_ns, period_ns, simulated):
        self.stage.stop(Tick(seq, stamp_ns, period_ns, simulated))

    def step(self, seq, stamp_ns, period_ns, simulated, raw, staleness):
        """`raw[k]`: input k's bytes (None: never written); returns output k's bytes or None."""
        values = {}
        ages = {}
        for (name, kind), data, age in zip(self.inputs, raw, staleness):
            values[name] = None if data is None else kind.from_buffer_copy(data)
            ages[name] = age
        outputs = Outputs(self.output_types)
        self.stage.step(Tick(seq, stamp_ns, period_ns, simulated), Inputs(values, ages), outputs)
        put = outputs._put
        return [bytes(put[name]) if name in put else None for name, _ in self.outputs]


def describe(error, tb=None):
    """An exception as the stage author reads it: its traceback (`tb`, else its own) without
    pliant's frames, then the exception."""
    here = os.path.dirname(os.path.abspath(__file__))
    def theirs(frame):
        # Neither pliant's frames nor the import machinery's (`<frozen importlib…>`).
        return not frame.filename.startswith("<frozen ") and os.path.dirname(os.path.abspath(frame.filename)) != here

    frames = [f for f in traceback.extract_tb(tb or error.__traceback__) if theirs(f)]
    lines = traceback.format_list(frames) + traceback.format_exception_only(type(error), error)
    return "".join(lines).rstrip()
