"""The exported function names of a Windows DLL (PE32+ export table) and of a Mach-O library (its symbol table).

Small readers for the test of the cross-compiled native FMUs (no third-party parser): each checks the format's
magic numbers and the bounds of every table it reads, and raises ValueError naming what is wrong.
"""

from __future__ import annotations

import struct

__all__ = ["macho_exports", "pe_exports"]


def _cstring(data: bytes, offset: int) -> str:
    if not 0 <= offset < len(data):
        raise ValueError(f"string offset {offset} outside the file ({len(data)} bytes)")
    end = data.find(b"\0", offset)
    if end < 0:
        raise ValueError(f"unterminated string at {offset}")
    return data[offset:end].decode("ascii")


def pe_exports(data: bytes) -> dict[str, object]:
    """``{"machine": int, "names": [...]}`` of a PE32+ image: the names in its export directory."""
    if data[:2] != b"MZ":
        raise ValueError("not a PE file: no MZ header")
    (pe,) = struct.unpack_from("<I", data, 0x3C)
    if data[pe : pe + 4] != b"PE\0\0":
        raise ValueError("not a PE file: no PE signature")
    machine, n_sections, _, _, _, opt_size, _ = struct.unpack_from("<HHIIIHH", data, pe + 4)
    opt = pe + 24
    (magic,) = struct.unpack_from("<H", data, opt)
    if magic != 0x20B:
        raise ValueError(f"not a PE32+ image (optional header magic {magic:#x})")
    export_rva, export_size = struct.unpack_from("<II", data, opt + 112)  # data directory 0
    sections = []
    for k in range(n_sections):
        off = opt + opt_size + 40 * k
        vsize, vaddr, raw_size, raw_ptr = struct.unpack_from("<IIII", data, off + 8)
        sections.append((vaddr, max(vsize, raw_size), raw_ptr))

    def at(rva: int) -> int:
        for vaddr, size, raw in sections:
            if vaddr <= rva < vaddr + size:
                return raw + rva - vaddr
        raise ValueError(f"RVA {rva:#x} is in no section")

    if export_rva == 0 or export_size == 0:
        return {"machine": machine, "names": []}
    d = at(export_rva)
    _, _, _, _, _, _, _, n_names, _, names_rva, _ = struct.unpack_from("<IIHHIIIIIII", data, d)
    names_at = at(names_rva)
    names = [_cstring(data, at(struct.unpack_from("<I", data, names_at + 4 * k)[0])) for k in range(n_names)]
    return {"machine": machine, "names": names}


_N_STAB, _N_TYPE, _N_EXT, _N_SECT = 0xE0, 0x0E, 0x01, 0x0E
_LC_SYMTAB = 0x2


def _thin_macho(data: bytes) -> tuple[int, list[str]]:
    magic, cputype, _, _, ncmds, _, _, _ = struct.unpack_from("<IiiIIIII", data, 0)
    if magic != 0xFEEDFACF:
        raise ValueError(f"not a 64-bit little-endian Mach-O file (magic {magic:#x})")
    off = 32
    names: list[str] = []
    for _ in range(ncmds):
        cmd, size = struct.unpack_from("<II", data, off)
        if size < 8 or off + size > len(data):
            raise ValueError("a load command runs past the end of the file")
        if cmd == _LC_SYMTAB:
            symoff, nsyms, stroff, strsize = struct.unpack_from("<IIII", data, off + 8)
            if symoff + 16 * nsyms > len(data) or stroff + strsize > len(data):
                raise ValueError("the symbol table runs past the end of the file")
            strings = data[stroff : stroff + strsize]
            for k in range(nsyms):
                strx, ntype, _, _, _ = struct.unpack_from("<IBBHQ", data, symoff + 16 * k)
                if ntype & _N_STAB or not ntype & _N_EXT or ntype & _N_TYPE != _N_SECT:
                    continue  # debugging entries, local symbols, undefined (imported) symbols
                names.append(_cstring(strings, strx))
        off += size
    return cputype, names


def macho_exports(data: bytes) -> dict[int, list[str]]:
    """``{cputype: [names]}`` of a Mach-O library (thin or universal): the external symbols it defines, without
    the leading underscore of C names."""
    (magic,) = struct.unpack_from(">I", data, 0)
    parts: list[bytes]
    if magic == 0xCAFEBABE:  # universal (fat) binary, big-endian headers
        (n,) = struct.unpack_from(">I", data, 4)
        parts = []
        for k in range(n):
            _, _, offset, size, _ = struct.unpack_from(">iiIII", data, 8 + 20 * k)
            if offset + size > len(data):
                raise ValueError(f"architecture {k} runs past the end of the universal file")
            parts.append(data[offset : offset + size])
    else:
        parts = [data]
    out = {}
    for part in parts:
        cputype, names = _thin_macho(part)
        out[cputype] = [n[1:] if n.startswith("_") else n for n in names]
    return out
