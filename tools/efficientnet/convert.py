#!/usr/bin/env python3
"""Converts a PyTorch checkpoint (.pth) into an f16 safetensors file, with the standard
library alone (no torch, no numpy).

Why this exists: the project ships EfficientNet-Lite0's ImageNet weights, which upstream
publishes only as a pickled PyTorch checkpoint. Unpickling can run arbitrary code and reading
one needs torch, so the conversion is done once, here, and the project only ever reads the
resulting safetensors file (a JSON header plus raw little-endian data) at run time. This
script never imports torch: a restricted Unpickler maps the few globals a state dict refers to
(torch's tensor-rebuild functions and storage classes, `collections.OrderedDict`) onto plain
records and refuses every other global, so the checkpoint cannot run code while it is read.

Both checkpoint layouts torch has written are read:
- the zip layout (torch >= 1.6): `<archive>/data.pkl` plus one `<archive>/data/<key>` entry of
  raw bytes per storage;
- the legacy layout (torch < 1.6): five pickles in a row (magic number, protocol version, system
  info, the object, the storage keys), then each storage as an int64 element count and its
  bytes.

Every floating-point tensor is written as F16 (rounded to nearest, ties to even, by `struct`'s
'e' format), under its original key; BatchNorm running statistics are kept, and
`num_batches_tracked` counters (training bookkeeping) are skipped. Any other integer tensor is
kept in its own dtype.

Usage: python3 tools/efficientnet/convert.py IN.pth OUT.safetensors
"""

import collections
import hashlib
import io
import json
import pickle
import struct
import sys
import zipfile

# torch storage class name -> (safetensors dtype, bytes per element, struct format char).
STORAGE_TYPES = {
    "DoubleStorage": ("F64", 8, "d"),
    "FloatStorage": ("F32", 4, "f"),
    "HalfStorage": ("F16", 2, "e"),
    "BFloat16Storage": ("BF16", 2, None),
    "LongStorage": ("I64", 8, "q"),
    "IntStorage": ("I32", 4, "i"),
    "ShortStorage": ("I16", 2, "h"),
    "CharStorage": ("I8", 1, "b"),
    "ByteStorage": ("U8", 1, "B"),
    "BoolStorage": ("BOOL", 1, "?"),
}
FLOAT_DTYPES = {"F64", "F32", "F16", "BF16"}
LEGACY_MAGIC = 0x1950A86A20F9469CFC6C


class StorageType:
    """A torch storage class, by name (torch.FloatStorage, ...)."""

    def __init__(self, name):
        if name not in STORAGE_TYPES:
            raise pickle.UnpicklingError(f"unsupported storage type torch.{name}")
        self.name = name
        self.dtype, self.itemsize, self.fmt = STORAGE_TYPES[name]


class Storage:
    """One storage: its dtype, key, element count and (once read) its raw bytes."""

    def __init__(self, stype, key, numel):
        self.stype, self.key, self.numel = stype, key, numel
        self.data = None  # bytes, filled in after unpickling
        self.view = None  # legacy views: (root Storage, element offset)

    def raw(self):
        if self.view is not None:
            root, offset = self.view
            b = root.raw()
            n = self.stype.itemsize
            return b[offset * n:(offset + self.numel) * n]
        if self.data is None:
            raise ValueError(f"storage {self.key} has no data")
        return self.data


class TensorRecord:
    """A strided view of a storage: what torch._utils._rebuild_tensor_v2 would build."""

    def __init__(self, storage, offset, size, stride):
        self.storage, self.offset, self.size, self.stride = storage, offset, tuple(size), tuple(stride)

    def numel(self):
        n = 1
        for s in self.size:
            n *= s
        return n

    def contiguous_bytes(self):
        """The tensor's elements in row-major order, as raw bytes."""
        item = self.storage.stype.itemsize
        raw = self.storage.raw()
        n = self.numel()
        expected, acc = [], 1
        for s in reversed(self.size):
            expected.append(acc)
            acc *= s
        expected.reverse()
        dense = all(st == ex or sz == 1 for st, ex, sz in zip(self.stride, expected, self.size))
        if dense:
            out = raw[self.offset * item:(self.offset + n) * item]
        else:
            # A general strided view: gather element by element (never hit by plain state dicts).
            parts = []
            idx = [0] * len(self.size)
            for _ in range(n):
                e = self.offset + sum(i * st for i, st in zip(idx, self.stride))
                parts.append(raw[e * item:(e + 1) * item])
                for d in reversed(range(len(idx))):
                    idx[d] += 1
                    if idx[d] < self.size[d]:
                        break
                    idx[d] = 0
            out = b"".join(parts)
        if len(out) != n * item:
            raise ValueError(f"tensor of shape {self.size} reaches past its storage ({len(out)} of {n * item} bytes)")
        return out


def rebuild_tensor_v2(storage, storage_offset, size, stride, requires_grad=False, backward_hooks=None, metadata=None):
    return TensorRecord(storage, storage_offset, size, stride)


def rebuild_tensor(storage, storage_offset, size, stride):
    return TensorRecord(storage, storage_offset, size, stride)


def rebuild_parameter(data, requires_grad=False, backward_hooks=None):
    return data


def rebuild_parameter_with_state(data, requires_grad, backward_hooks, state):
    return data


ALLOWED = {
    ("collections", "OrderedDict"): collections.OrderedDict,
    ("torch._utils", "_rebuild_tensor_v2"): rebuild_tensor_v2,
    ("torch._utils", "_rebuild_tensor"): rebuild_tensor,
    ("torch._utils", "_rebuild_parameter"): rebuild_parameter,
    ("torch._utils", "_rebuild_parameter_with_state"): rebuild_parameter_with_state,
}


class RestrictedUnpickler(pickle.Unpickler):
    """Maps torch's globals to the records above; refuses every other global."""

    def __init__(self, f, persistent):
        super().__init__(f)
        self._persistent = persistent

    def find_class(self, module, name):
        if (module, name) in ALLOWED:
            return ALLOWED[(module, name)]
        if module == "torch" and name in STORAGE_TYPES:
            return StorageType(name)
        raise pickle.UnpicklingError(f"refusing global {module}.{name}")

    def persistent_load(self, pid):
        return self._persistent(pid)


class PlainUnpickler(pickle.Unpickler):
    """For the legacy layout's header pickles, which hold only plain values."""

    def find_class(self, module, name):
        raise pickle.UnpicklingError(f"refusing global {module}.{name}")


def load_zip(path):
    storages = {}
    with zipfile.ZipFile(path) as z:
        names = z.namelist()
        pkl = [n for n in names if n.endswith("/data.pkl") or n == "data.pkl"]
        if len(pkl) != 1:
            raise ValueError(f"{path}: expected one data.pkl in the archive, found {pkl}")
        prefix = pkl[0][: -len("data.pkl")]
        order = "little"
        if prefix + "byteorder" in names:
            order = z.read(prefix + "byteorder").decode().strip()
        if order != "little":
            raise ValueError(f"{path}: big-endian checkpoints are not supported")

        def persistent(pid):
            typename, stype, key, _location, numel = pid[:5]
            if typename != "storage":
                raise pickle.UnpicklingError(f"unknown persistent id {typename!r}")
            if key not in storages:
                storages[key] = Storage(stype, key, numel)
            return storages[key]

        obj = RestrictedUnpickler(io.BytesIO(z.read(pkl[0])), persistent).load()
        for key, s in storages.items():
            s.data = z.read(f"{prefix}data/{key}")
            if len(s.data) != s.numel * s.stype.itemsize:
                # numel is the element count in old writers and the byte count in new ones
                # (typed storages are saved untyped); the entry's length settles it.
                if len(s.data) != s.numel:
                    raise ValueError(f"storage {key}: {len(s.data)} bytes, expected {s.numel} elements")
                s.numel = len(s.data) // s.stype.itemsize
    return obj


def load_legacy(path):
    storages = {}
    with open(path, "rb") as f:
        magic = PlainUnpickler(f).load()
        if magic != LEGACY_MAGIC:
            raise ValueError(f"{path}: not a torch checkpoint (bad magic number)")
        version = PlainUnpickler(f).load()
        if version != 1001:
            raise ValueError(f"{path}: unsupported legacy protocol version {version}")
        sys_info = PlainUnpickler(f).load()
        if not sys_info.get("little_endian", True):
            raise ValueError(f"{path}: big-endian checkpoints are not supported")

        def persistent(pid):
            typename = pid[0]
            if typename != "storage":
                raise pickle.UnpicklingError(f"unknown persistent id {typename!r}")
            stype, root_key, _location, numel, view = pid[1:6]
            if root_key not in storages:
                storages[root_key] = Storage(stype, root_key, numel)
            root = storages[root_key]
            if view is None:
                return root
            view_key, offset, view_numel = view
            if view_key not in storages:
                v = Storage(stype, view_key, view_numel)
                v.view = (root, offset)
                storages[view_key] = v
            return storages[view_key]

        obj = RestrictedUnpickler(f, persistent).load()
        keys = PlainUnpickler(f).load()
        for key in keys:
            s = storages[key]
            (numel,) = struct.unpack("<q", f.read(8))
            if numel != s.numel:
                raise ValueError(f"storage {key}: {numel} elements on disk, {s.numel} in the pickle")
            s.data = f.read(numel * s.stype.itemsize)
            if len(s.data) != numel * s.stype.itemsize:
                raise ValueError(f"storage {key}: file truncated")
    return obj


def load_checkpoint(path):
    if zipfile.is_zipfile(path):
        obj = load_zip(path)
    else:
        obj = load_legacy(path)
    if isinstance(obj, dict) and not any(isinstance(v, TensorRecord) for v in obj.values()):
        for k in ("state_dict", "model"):
            if isinstance(obj.get(k), dict):
                obj = obj[k]
                break
    if not isinstance(obj, dict):
        raise ValueError(f"{path}: the checkpoint holds a {type(obj).__name__}, not a state dict")
    return obj


def to_f16(raw, dtype, fmt, n, key):
    if dtype == "F16":
        return raw
    if dtype == "BF16":
        # bf16 is the top half of an f32.
        vals = struct.unpack(f"<{n}f", b"".join(b"\x00\x00" + raw[i:i + 2] for i in range(0, len(raw), 2)))
    else:
        vals = struct.unpack(f"<{n}{fmt}", raw)
    try:
        return struct.pack(f"<{n}e", *vals)
    except OverflowError as e:
        raise ValueError(f"{key}: a value lies outside f16's range ({e})") from None


def sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def convert(src, dst):
    state = load_checkpoint(src)
    header, blobs, offset, params, skipped = {}, [], 0, 0, []
    for key in sorted(state):
        t = state[key]
        if not isinstance(t, TensorRecord):
            raise ValueError(f"{key}: not a tensor ({type(t).__name__})")
        if key.endswith("num_batches_tracked"):
            skipped.append(key)
            continue
        st = t.storage.stype
        raw = t.contiguous_bytes()
        n = t.numel()
        if st.dtype in FLOAT_DTYPES:
            data, dtype = to_f16(raw, st.dtype, st.fmt, n, key), "F16"
        else:
            data, dtype = raw, st.dtype
        header[key] = {"dtype": dtype, "shape": list(t.size), "data_offsets": [offset, offset + len(data)]}
        blobs.append(data)
        offset += len(data)
        params += n
    header["__metadata__"] = {
        "format": "pt",
        "source": src.rsplit("/", 1)[-1],
        "source_sha256": sha256(src),
        "converted_by": "tools/efficientnet/convert.py",
    }
    head = json.dumps(header, separators=(",", ":")).encode()
    head += b" " * (-len(head) % 8)  # keep the data 8-byte aligned
    with open(dst, "wb") as f:
        f.write(struct.pack("<Q", len(head)))
        f.write(head)
        for b in blobs:
            f.write(b)
    return len(header) - 1, params, skipped


def main(argv):
    if len(argv) != 3:
        sys.stderr.write(__doc__.rsplit("Usage: ", 1)[-1])
        return 2
    tensors, params, skipped = convert(argv[1], argv[2])
    sys.stdout.write(f"{argv[2]}: {tensors} tensors, {params} values ({params / 1e6:.2f} M) as F16; skipped {len(skipped)} num_batches_tracked\n")
    sys.stdout.write(f"sha256 {sha256(argv[2])}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
