#!/usr/bin/env python3
"""Sends the UDP payloads of a pcap capture to a gridlock ASTERIX listener, over and
over, at a given datagram rate (0: as fast as this process can), and prints what was
sent. With the service's /api/v1/stats before and after, it measures the datagrams the
kernel dropped (asterix.udp_kernel_drops) against those counted (asterix.datagrams).

Usage: scripts/udp-flood.py CAPTURE HOST:PORT --datagrams N [--rate R]
"""
import argparse
import socket
import struct
import time


def payloads(path):
    data = open(path, "rb").read()
    endian = "<" if data[:4] == b"\xd4\xc3\xb2\xa1" else ">"
    at, out = 24, []
    while at + 16 <= len(data):
        _, _, caplen, _ = struct.unpack(endian + "IIII", data[at:at + 16])
        frame = data[at + 16:at + 16 + caplen]
        at += 16 + caplen
        # Ethernet + IPv4 (header length from IHL) + UDP.
        if len(frame) < 42 or frame[12:14] != b"\x08\x00" or frame[23] != 17:
            continue
        ihl = (frame[14] & 0x0F) * 4
        out.append(frame[14 + ihl + 8:])
    return out


def main():
    p = argparse.ArgumentParser()
    p.add_argument("capture")
    p.add_argument("to")
    p.add_argument("--datagrams", type=int, required=True)
    p.add_argument("--rate", type=float, default=0.0)
    a = p.parse_args()
    host, port = a.to.rsplit(":", 1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    grams = payloads(a.capture)
    start = time.monotonic()
    for i in range(a.datagrams):
        if a.rate > 0:
            due = start + i / a.rate
            while time.monotonic() < due:
                pass
        sock.sendto(grams[i % len(grams)], (host, int(port)))
    took = time.monotonic() - start
    print(f"sent {a.datagrams} datagrams in {took:.3f} s: {a.datagrams / took:.0f}/s")


if __name__ == "__main__":
    main()
