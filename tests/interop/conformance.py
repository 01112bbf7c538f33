"""The real capture decoded by gridlock and by asterix-decoder (CroatiaControl's C++
decoder, PyPI `asterix-decoder`): same records, same lengths, same values.

usage: python conformance.py GRIDLOCK_BINARY CAPTURE.pcap"""

import sys

import asterix

from common import Checker, flatten, gridlock_decode, udp_payloads

# Items gridlock decodes, and their fields, named as asterix-decoder names them.
FIELDS = {
    48: {
        "I010": ["SAC", "SIC"],
        "I140": ["ToD"],
        "I020": ["TYP", "SIM", "RDP", "SPI", "RAB", "TST"],
        "I040": ["RHO", "THETA"],
        "I070": ["V", "G", "L", "Mode3A"],
        "I090": ["V", "G", "FL"],
        "I220": ["ACAddr"],
        "I161": ["Tn"],
        "I042": ["X", "Y"],
        "I200": ["CGS", "CHdg"],
        "I170": ["CNF", "RAD"],
    },
    34: {
        "I010": ["SAC", "SIC"],
        "I000": ["MsgTyp"],
        "I030": ["ToD"],
        "I020": ["Azi"],
        "I041": ["RotS"],
        "I120": ["Height", "LAT", "Lon"],
        "I090": ["RngErr", "AziErr"],
    },
}


# asterix-decoder scales I034/120 by 0.00002145767 (rounded) instead of 180/2^23: the
# results differ by up to 0.3 LSB at 44 degrees.
TOLERANCE = {("I120", "LAT"): 180 / 2**23, ("I120", "Lon"): 180 / 2**23}


def compare(check, where, expected, got):
    """Every field gridlock decodes that asterix-decoder printed for this record."""
    fields = FIELDS[expected["category"]]
    for item, names in fields.items():
        if item not in expected:
            check.true(f"{where} {item}: gridlock has it, asterix-decoder does not", item not in got)
            continue
        check.true(f"{where} {item} missing in gridlock's output", item in got)
        if item not in got:
            continue
        e = flatten(expected[item])
        for name in names:
            if name in e:
                tol = TOLERANCE.get((item, name), 1e-9)
                check.eq(f"{where} {item}/{name}", e[name], got[item].get(name), tol)


def main():
    gridlock, capture = sys.argv[1], sys.argv[2]
    check = Checker("conformance (asterix-decoder vs gridlock on the real capture)")
    expected = []
    for _, payload in udp_payloads(capture):
        expected.extend(asterix.parse(payload))
    got = gridlock_decode(gridlock, capture)
    errors = [g for g in got if "error" in g or "skipped_category" in g]
    check.true(f"gridlock reported {errors[:3]}", not errors)
    check.eq("record count", len(expected), len(got))
    counts = {c: sum(1 for e in expected if e["category"] == c) for c in (34, 48)}
    print(f"  capture: {counts[48]} CAT048 and {counts[34]} CAT034 records")
    for i, (e, g) in enumerate(zip(expected, got)):
        where = f"record {i} (CAT{e['category']:03})"
        check.eq(f"{where} category", e["category"], g.get("category"))
        check.eq(f"{where} length", e["len"], g.get("len"))
        compare(check, where, e, g)
    sys.exit(0 if check.finish() else 1)


if __name__ == "__main__":
    main()
