#!/usr/bin/env python3
"""Independent reference for neat-can's CRC and frame layout.

Written from the specifications only (SAE J1850 CRC-8: poly 0x1D, init 0xFF,
xorout 0xFF, MSB first; the DBC's Intel bit positions and scalings), sharing
no code with the Rust crate. Prints the vectors committed next to this file:
    python3 gen_vectors.py > vectors.txt
"""

def crc8_j1850(data: bytes) -> int:
    reg = 0xFF
    for byte in data:
        reg ^= byte
        for _ in range(8):
            reg = ((reg << 1) ^ 0x1D) & 0xFF if reg & 0x80 else (reg << 1) & 0xFF
    return reg ^ 0xFF

def put(word: int, start: int, length: int, raw: int) -> int:
    raw &= (1 << length) - 1  # two's complement for negative raws
    return word | (raw << start)

def frame(can_id: int, data_id: int, counter: int, fields) -> str:
    word = put(0, 8, 4, counter)
    for start, length, phys, scale in fields:
        word = put(word, start, length, round(phys / scale))
    data = bytearray(word.to_bytes(8, "little"))
    data[0] = crc8_j1850(data_id.to_bytes(2, "little") + bytes(data[1:]))
    return f"{can_id:03X}#{data.hex().upper()}"

print("# crc8 <hex input> <crc>")
for msg in [b"123456789", b"", b"\x00", b"\xff", b"\x00\x00\x00\x00", b"\xf2\x01\x83",
            b"\x0f\xaa\x00\x55", b"\x00\xff\x55\x11", b"\x33\x22\x55\xaa\xbb\xcc\xdd\xee\xff",
            b"\x92\x6b\x55", b"\xff\xff\xff\xff"]:
    print(f"crc8 {msg.hex() or '-'} {crc8_j1850(msg):02X}")

print("# frame <message> <counter> <values...> <ID#DATA>")
act = [(12, 4, 2, 1), (16, 16, -0.25, 0.0001), (32, 16, 0.5, 0.0001), (48, 16, 0.0, 0.0001)]
print("frame Actuation 0 2 -0.25 0.5 0", frame(0x120, 0x4E43, 0, act))
act2 = [(12, 4, 3, 1), (16, 16, 1.0, 0.0001), (32, 16, 0.0, 0.0001), (48, 16, 0.75, 0.0001)]
print("frame Actuation 15 3 1 0 0.75", frame(0x120, 0x4E43, 15, act2))
sts = [(12, 4, 1, 1), (16, 16, 0x0A05, 1), (32, 11, 17, 1), (43, 1, 0, 1), (44, 10, 120, 1), (54, 10, 85, 1)]
print("frame RuntimeStatus 7 1 2565 17 120 85 0", frame(0x310, 0x4E45, 7, sts))
sts = [(12, 4, 2, 1), (16, 16, 0x8000, 1), (32, 11, 2047, 1), (43, 1, 1, 1), (44, 10, 3, 1), (54, 10, 1023, 1)]
print("frame RuntimeStatus 8 2 32768 2047 3 1023 1", frame(0x310, 0x4E45, 8, sts))
vsp = [(16, 16, 12.34, 0.01), (32, 16, -0.1234, 0.0001)]
print("frame VehicleSpeed 3 12.34 -0.1234", frame(0x0B0, 0x4E42, 3, vsp))
rtg = [(16, 16, 1.5, 0.01), (32, 16, -42.25, 0.01)]
print("frame RouteTarget 9 1.5 -42.25", frame(0x200, 0x4E44, 9, rtg))
dhb = [(16, 1, 1, 1), (17, 1, 0, 1), (18, 1, 1, 1), (19, 1, 0, 1)]
print("frame DriverHeartbeat 14 1 0 1 0", frame(0x0A0, 0x4E41, 14, dhb))
