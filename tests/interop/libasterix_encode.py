"""Traffic encoded by libasterix (Zoran Bošnjak's pure Python codec, PyPI `libasterix`)
is decoded by gridlock with equal values. Random records of CAT048 (edition 1.31),
CAT034 (1.29), CAT021 (2.6) and CAT063 (1.6, another system's sensor status), with random subsets of the items gridlock reads and
items it must skip (compound, repetitive, explicit), several records per block and
several blocks back to back. The expected values are libasterix's own reading of what
it wrote.

usage: python libasterix_encode.py GRIDLOCK_BINARY WORK_DIR [SEED]"""

import os
import random
import sys

from asterix.base import Bits, RawDatablock
import asterix.generated as gen

from common import Checker, gridlock_decode

C48, C34, C21, C63 = gen.Cat_048_1_31, gen.Cat_034_1_29, gen.Cat_021_2_6, gen.Cat_063_1_6


def maybe(rng, p=0.7):
    return rng.random() < p


def cat048(rng):
    items = {"010": (("SAC", rng.randrange(256)), ("SIC", rng.randrange(256)))}
    if maybe(rng):
        items["140"] = (rng.randrange(128 * 86400) / 128, "s")
    if maybe(rng):
        first = rng.randrange(128)
        items["020"] = [first] if maybe(rng, 0.5) else [first, rng.randrange(128)]
    if maybe(rng):
        items["040"] = (("RHO", (rng.randrange(65536) / 256, "NM")),
                        ("THETA", (rng.randrange(65536) * 360 / 65536, "°")))
    if maybe(rng):
        code = "".join(str(rng.randrange(8)) for _ in range(4))
        items["070"] = (rng.randrange(2), rng.randrange(2), rng.randrange(2), 0, ("MODE3A", code))
    if maybe(rng):
        # libasterix's description of I048/090 reads FL unsigned; the specification (and
        # asterix-decoder, and gridlock) read it as two's complement: stay at FL >= 0.
        items["090"] = (rng.randrange(2), rng.randrange(2), (rng.randrange(0, 6000) / 4, "FL"))
    if maybe(rng, 0.4):
        items["130"] = {"SRL": rng.randrange(256), "PAM": rng.randrange(256)}
    if maybe(rng):
        items["220"] = rng.randrange(1 << 24)
    if maybe(rng, 0.3):
        items["250"] = [rng.randrange(1 << 64) for _ in range(rng.randrange(1, 4))]
    if maybe(rng):
        items["161"] = rng.randrange(4096)
    if maybe(rng):
        items["042"] = (("X", (rng.randrange(-32768, 32768) / 128, "NM")),
                        ("Y", (rng.randrange(-32768, 32768) / 128, "NM")))
    if maybe(rng):
        items["200"] = (("GSP", (rng.randrange(65536) / 16384, "NM/s")),
                        ("HDG", (rng.randrange(65536) * 360 / 65536, "°")))
    if maybe(rng):
        items["170"] = [rng.randrange(128)] if maybe(rng) else [rng.randrange(128), rng.randrange(128)]
    if maybe(rng, 0.3):
        items["230"] = rng.randrange(65536)
    if maybe(rng, 0.3):
        items["120"] = {"CAL": rng.randrange(1024), "RDS": [rng.randrange(1 << 48)]}
    if maybe(rng, 0.2):
        items["080"] = rng.randrange(65536)
    return C48.cv_record.create(items)


def cat034(rng):
    items = {
        "010": (("SAC", rng.randrange(256)), ("SIC", rng.randrange(256))),
        "000": rng.choice([1, 2, 3, 4]),
    }
    if maybe(rng):
        items["030"] = (rng.randrange(128 * 86400) / 128, "s")
    if maybe(rng):
        items["020"] = (rng.randrange(256) * 360 / 256, "°")
    if maybe(rng):
        items["041"] = (rng.randrange(65536) / 128, "s")
    if maybe(rng, 0.4):
        items["050"] = {"COM": rng.randrange(256), "SSR": rng.randrange(256)}
    if maybe(rng, 0.3):
        items["070"] = [rng.randrange(65536) for _ in range(rng.randrange(1, 3))]
    if maybe(rng):
        items["120"] = (("HGT", (rng.randrange(-500, 3000), "m")),
                        ("LAT", (rng.randrange(-(1 << 21), 1 << 21) * 180 / 2**23, "°")),
                        ("LON", (rng.randrange(-(1 << 22), 1 << 22) * 180 / 2**23, "°")))
    if maybe(rng):
        items["090"] = (("RNG", (rng.randrange(-128, 128) / 128, "NM")),
                        ("AZM", (rng.randrange(-128, 128) * 360 / 2**14, "°")))
    return C34.cv_record.create(items)


def cat021(rng):
    items = {
        "010": (("SAC", rng.randrange(256)), ("SIC", rng.randrange(256))),
        # ATP/ARC/RC/RAB, then DCR GBS SIM TST SAA CL.
        "040": [rng.randrange(128), rng.randrange(128)] if maybe(rng) else [rng.randrange(128)],
    }
    if maybe(rng):
        items["071"] = (rng.randrange(128 * 86400) / 128, "s")
    elif maybe(rng):
        items["073"] = (rng.randrange(128 * 86400) / 128, "s")
    if maybe(rng):
        items["131"] = (("LAT", (rng.randrange(-(1 << 29), 1 << 29) * 180 / 2**30, "°")),
                        ("LON", (rng.randrange(-(1 << 30), 1 << 30) * 180 / 2**30, "°")))
    if maybe(rng):
        items["130"] = (("LAT", (rng.randrange(-(1 << 22), 1 << 22) * 180 / 2**23, "°")),
                        ("LON", (rng.randrange(-(1 << 23), 1 << 23) * 180 / 2**23, "°")))
    if maybe(rng):
        items["080"] = rng.randrange(1 << 24)
    if maybe(rng):
        items["140"] = (rng.randrange(-1000, 10000) * 6.25, "ft")
    if maybe(rng):
        exts = [rng.randrange(128), rng.randrange(128)]
        items["090"] = exts if maybe(rng) else exts[:1]
    if maybe(rng):
        items["210"] = rng.randrange(4) << 3 | rng.randrange(8)
    if maybe(rng):
        items["145"] = (rng.randrange(-60, 6000) / 4, "FL")
    if maybe(rng, 0.3):
        items["016"] = rng.randrange(256)
    if maybe(rng, 0.3):
        items["220"] = {"WS": rng.randrange(65536), "TRB": rng.randrange(256)}
    if maybe(rng, 0.3):
        items["295"] = {"AOS": rng.randrange(256), "GH": rng.randrange(256), "SCC": rng.randrange(256)}
    return C21.cv_record.create(items)


def cat063(rng):
    items = {
        "010": (("SAC", rng.randrange(256)), ("SIC", rng.randrange(256))),
        "050": (("SAC", rng.randrange(256)), ("SIC", rng.randrange(256))),
    }
    if maybe(rng):
        items["015"] = rng.randrange(256)
    if maybe(rng):
        items["030"] = (rng.randrange(128 * 86400) / 128, "s")
    if maybe(rng):
        first = rng.randrange(128)
        items["060"] = [first] if maybe(rng, 0.5) else [first, rng.randrange(128)]
    if maybe(rng):
        items["070"] = (rng.randrange(-32768, 32768), "ms")
    for item, gain, bias in (("080", "SRG", "SRB"), ("090", "PRG", "PRB")):
        if maybe(rng):
            items[item] = ((gain, (rng.randrange(-32768, 32768) * 1e-5, "")),
                           (bias, (rng.randrange(-32768, 32768) / 128, "NM")))
    for item in ("081", "091", "092"):
        if maybe(rng):
            items[item] = (rng.randrange(-32768, 32768) * 360 / 65536, "°")
    return C63.cv_record.create(items)


def q(item, name, unit):
    return item.variation.get_item(name).variation.content.as_quantity(unit)


def expected_048(r):
    e = {"category": 48}
    i = r.get_item("010")
    e["I010"] = {"SAC": i.variation.get_item("SAC").as_uint(), "SIC": i.variation.get_item("SIC").as_uint()}
    if (i := r.get_item("140")) is not None:
        e["I140"] = {"ToD": i.variation.content.as_quantity("s")}
    if (i := r.get_item("020")) is not None:
        v = i.variation
        e["I020"] = {k: v.get_item(k).as_uint() for k in ("TYP", "SIM", "RDP", "SPI", "RAB")}
        tst = v.get_item("TST")
        e["I020"]["TST"] = tst.as_uint() if tst is not None else 0
    if (i := r.get_item("040")) is not None:
        e["I040"] = {"RHO": q(i, "RHO", "NM"), "THETA": q(i, "THETA", "°")}
    if (i := r.get_item("070")) is not None:
        v = i.variation
        e["I070"] = {"V": v.get_item("V").as_uint(), "G": v.get_item("G").as_uint(),
                     "L": v.get_item("L").as_uint(),
                     "Mode3A": v.get_item("MODE3A").variation.content.as_string()}
    if (i := r.get_item("090")) is not None:
        v = i.variation
        e["I090"] = {"V": v.get_item("V").as_uint(), "G": v.get_item("G").as_uint(), "FL": q(i, "FL", "FL")}
    if (i := r.get_item("220")) is not None:
        e["I220"] = {"ACAddr": f"{i.as_uint():06X}"}
    if (i := r.get_item("161")) is not None:
        e["I161"] = {"Tn": i.variation.get_item("TRN").as_uint()}
    if (i := r.get_item("042")) is not None:
        e["I042"] = {"X": q(i, "X", "NM"), "Y": q(i, "Y", "NM")}
    if (i := r.get_item("200")) is not None:
        e["I200"] = {"CGS": q(i, "GSP", "NM/s") * 3600, "CHdg": q(i, "HDG", "°")}
    if (i := r.get_item("170")) is not None:
        e["I170"] = {"CNF": i.variation.get_item("CNF").as_uint(), "RAD": i.variation.get_item("RAD").as_uint()}
    return e


def expected_034(r):
    i = r.get_item("010")
    e = {"category": 34,
         "I010": {"SAC": i.variation.get_item("SAC").as_uint(), "SIC": i.variation.get_item("SIC").as_uint()},
         "I000": {"MsgTyp": r.get_item("000").as_uint()}}
    if (i := r.get_item("030")) is not None:
        e["I030"] = {"ToD": i.variation.content.as_quantity("s")}
    if (i := r.get_item("020")) is not None:
        e["I020"] = {"Azi": i.variation.content.as_quantity("°")}
    if (i := r.get_item("041")) is not None:
        e["I041"] = {"RotS": i.variation.content.as_quantity("s")}
    if (i := r.get_item("120")) is not None:
        e["I120"] = {"Height": q(i, "HGT", "m"), "LAT": q(i, "LAT", "°"), "Lon": q(i, "LON", "°")}
    if (i := r.get_item("090")) is not None:
        e["I090"] = {"RngErr": q(i, "RNG", "NM"), "AziErr": q(i, "AZM", "°")}
    return e


def expected_021(r):
    i = r.get_item("010")
    e = {"category": 21,
         "I010": {"SAC": i.variation.get_item("SAC").as_uint(), "SIC": i.variation.get_item("SIC").as_uint()}}
    v = r.get_item("040").variation
    sim, tst = v.get_item("SIM"), v.get_item("TST")
    e["I040"] = {"SIM": sim.as_uint() if sim is not None else 0, "TST": tst.as_uint() if tst is not None else 0}
    t = r.get_item("071") or r.get_item("073")
    if t is not None:
        e["time_of_day_s"] = t.variation.content.as_quantity("s")
    p = r.get_item("131")
    if p is not None:
        e["position"] = {"lat": q(p, "LAT", "°"), "lon": q(p, "LON", "°")}
    elif (p := r.get_item("130")) is not None:
        e["position"] = {"lat": q(p, "LAT", "°"), "lon": q(p, "LON", "°")}
    if (i := r.get_item("080")) is not None:
        e["I080"] = {"TAddr": f"{i.as_uint():06X}"}
    if (i := r.get_item("090")) is not None:
        e["I090"] = {"NUCp_or_NIC": i.variation.get_item("NUCPNIC").as_uint()}
        nacp = i.variation.get_item("NACP")
        if nacp is not None:
            e["I090"]["NACp"] = nacp.as_uint()
    if (i := r.get_item("210")) is not None:
        e["I210"] = {"VN": i.variation.get_item("VN").as_uint()}
    if (i := r.get_item("140")) is not None:
        e["I140"] = {"GH": i.variation.content.as_quantity("ft")}
    if (i := r.get_item("145")) is not None:
        e["I145"] = {"FL": i.variation.content.as_quantity("FL")}
    return e


def expected_063(r):
    def source(item):
        i = r.get_item(item)
        return {"SAC": i.variation.get_item("SAC").as_uint(), "SIC": i.variation.get_item("SIC").as_uint()}
    e = {"category": 63, "I010": source("010"), "I050": source("050")}
    if (i := r.get_item("015")) is not None:
        e["I015"] = {"SID": i.as_uint()}
    if (i := r.get_item("030")) is not None:
        e["I030"] = {"TOD": i.variation.content.as_quantity("s")}
    if (i := r.get_item("060")) is not None:
        e["I060"] = {"CON": i.variation.get_item("CON").as_uint()}
    if (i := r.get_item("070")) is not None:
        e["I070"] = {"TSB": i.variation.content.as_quantity("ms")}
    for item, gain, bias in (("080", "SRG", "SRB"), ("090", "PRG", "PRB")):
        if (i := r.get_item(item)) is not None:
            e["I" + item] = {gain: q(i, gain, ""), bias: q(i, bias, "NM")}
    for item, name in (("081", "SAB"), ("091", "PAB"), ("092", "PEB")):
        if (i := r.get_item(item)) is not None:
            e["I" + item] = {name: i.variation.content.as_quantity("°")}
    return e


def main():
    gridlock, work = sys.argv[1], sys.argv[2]
    seed = int(sys.argv[3]) if len(sys.argv) > 3 else 1
    rng = random.Random(seed)
    makers = [(C48, cat048, expected_048), (C34, cat034, expected_034), (C21, cat021, expected_021),
              (C63, cat063, expected_063)]
    data, expected = b"", []
    for _ in range(120):
        cat, make, expect = rng.choice(makers)
        records = [make(rng) for _ in range(rng.randrange(1, 8))]
        block = cat.create(records).unparse().to_bytes()
        data += block
        # libasterix reads back what it wrote: those values are the reference.
        raw = RawDatablock.parse(Bits.from_bytes(block))
        for r in cat.cv_uap.parse(raw[0].get_raw_records()):
            expected.append(expect(r))
    os.makedirs(work, exist_ok=True)
    path = os.path.join(work, "libasterix.raw")
    open(path, "wb").write(data)
    got = gridlock_decode(gridlock, path)
    check = Checker(f"libasterix -> gridlock ({len(expected)} records, {len(data)} octets, seed {seed})")
    check.eq("record count", len(expected), len(got))
    for n, (e, g) in enumerate(zip(expected, got)):
        check.true(f"record {n}: gridlock reported {g}", "error" not in g)
        for item, fields in e.items():
            if item == "category":
                check.eq(f"record {n} category", fields, g.get("category"))
                continue
            if not isinstance(fields, dict):
                check.eq(f"record {n} {item}", fields, g.get(item))
                continue
            got_item = g.get(item)
            check.true(f"record {n} CAT{e['category']:03} {item} missing: {g}", got_item is not None)
            for name, value in fields.items():
                check.eq(f"record {n} CAT{e['category']:03} {item}/{name}", value,
                         (got_item or {}).get(name), 1e-9)
        for item in g:
            if item.startswith("I") and item not in e:
                check.true(f"record {n} {item}: gridlock has it, libasterix did not write it", False)
    sys.exit(0 if check.finish() else 1)


if __name__ == "__main__":
    main()
