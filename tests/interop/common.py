"""Helpers shared by the interoperability checks: run gridlock, read pcap files,
flatten asterix-decoder's output, compare values."""

import json
import struct
import subprocess


def gridlock_decode(gridlock, path):
    out = subprocess.run([gridlock, "decode", path], check=True, capture_output=True).stdout
    return [json.loads(line) for line in out.splitlines()]


def udp_payloads(path):
    """(time, payload) of every UDP datagram of a little- or big-endian microsecond pcap
    over Ethernet/IPv4 (the shape of the shipped capture and of what write_pcap writes)."""
    data = open(path, "rb").read()
    endian = "<" if data[:4] == b"\xd4\xc3\xb2\xa1" else ">"
    linktype = struct.unpack(endian + "I", data[20:24])[0]
    assert linktype == 1, linktype
    at, out = 24, []
    while at < len(data):
        sec, usec, incl, _ = struct.unpack(endian + "IIII", data[at:at + 16])
        frame = data[at + 16:at + 16 + incl]
        at += 16 + incl
        ip = frame[14:]
        ihl = (ip[0] & 0x0F) * 4
        assert ip[9] == 17
        udp = ip[ihl:]
        length = struct.unpack(">H", udp[4:6])[0]
        out.append((sec + usec * 1e-6, udp[8:length]))
    return out


def write_pcap(path, datagrams, port=8600):
    """A pcap of UDP datagrams to 127.0.0.1:port, Ethernet framing."""
    with open(path, "wb") as f:
        f.write(struct.pack("<IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 65535, 1))
        for i, d in enumerate(datagrams):
            udp = struct.pack(">HHHH", 40000, port, 8 + len(d), 0) + d
            ip = struct.pack(">BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), i & 0xFFFF, 0, 64, 17, 0,
                             bytes([127, 0, 0, 1]), bytes([127, 0, 0, 1])) + udp
            frame = b"\x00" * 12 + b"\x08\x00" + ip
            f.write(struct.pack("<IIII", 1_700_000_000 + i, 0, len(frame), len(frame)))
            f.write(frame)


def flatten(item):
    """asterix-decoder's {"FIELD": {"val": v, ...}} as {"FIELD": v}."""
    if isinstance(item, list):
        return [flatten(x) for x in item]
    out = {}
    for k, v in item.items():
        if isinstance(v, dict) and "val" in v:
            out[k] = v["val"]
        elif isinstance(v, (dict, list)):
            out[k] = flatten(v)
    return out


def same(a, b, tol=1e-9):
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return abs(a - b) <= tol
    return str(a) == str(b)


class Checker:
    def __init__(self, name):
        self.name, self.checked, self.failures = name, 0, []

    def eq(self, what, expected, got, tol=1e-9):
        self.checked += 1
        if not same(expected, got, tol):
            self.failures.append(f"{what}: expected {expected!r}, got {got!r}")

    def true(self, what, cond):
        self.checked += 1
        if not cond:
            self.failures.append(what)

    def finish(self):
        for f in self.failures[:40]:
            print(f"  FAIL {f}")
        status = "ok" if not self.failures else f"{len(self.failures)} FAILED"
        print(f"{self.name}: {self.checked} values compared, {status}")
        return not self.failures
