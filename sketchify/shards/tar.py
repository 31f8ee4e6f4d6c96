"""The tar bytes of a shard, written here and only here (no ``tarfile`` on the write path).

A tar archive is its members one after another (a 512-byte header, the data, zero padding to
a whole block), then two zero blocks and zero padding to a multiple of the record size (10240
bytes). Every header has mtime 0, mode 0644, uid/gid 0 and no owner names, so the same members
give the same bytes. ``ShardWriter`` writes whole shards with these functions, and relabel's
parts (members only, joined later) with the same ones, so both give the same bytes.
"""

from __future__ import annotations

import tarfile

BLOCK = tarfile.BLOCKSIZE  # 512
RECORD = tarfile.RECORDSIZE  # 10240
MODE, MTIME = 0o644, 0


def member_header(name: str, size: int) -> bytes:
    """The tar header ``tarfile`` writes for a regular member (PAX format, mtime 0, mode 0644,
    uid/gid 0, no owner names): a plain ustar block for short ASCII names, built here directly
    because tarfile's generic path is most of the writing time; anything else goes to tarfile."""
    raw = name.encode("ascii", "strict") if name.isascii() else b""
    if not raw or len(raw) > 100 or size >= 8**11:
        info = tarfile.TarInfo(name)
        info.size, info.mtime, info.mode = size, MTIME, MODE
        info.uid = info.gid = 0
        info.uname = info.gname = ""
        info.type = tarfile.REGTYPE
        return info.tobuf(tarfile.PAX_FORMAT, "utf-8", "surrogateescape")
    head = b"".join((
        raw.ljust(100, b"\0"),
        b"%07o\0" % MODE, b"%07o\0" % 0, b"%07o\0" % 0,
        b"%011o\0" % size, b"%011o\0" % MTIME,
        b"        ",  # checksum, counted as spaces
        tarfile.REGTYPE, b"\0" * 100, tarfile.POSIX_MAGIC,
        b"\0" * 32, b"\0" * 32, b"\0" * 8, b"\0" * 8, b"\0" * 155,  # owner, group, dev: none
    )).ljust(BLOCK, b"\0")  # fmt: skip
    chksum = b"%06o\0" % sum(head)
    return head[:148] + chksum + head[155:]


def member(name: str, data: bytes) -> bytes:
    """One member: its header, its data, zero padding to a whole block."""
    return member_header(name, len(data)) + data + b"\0" * (-len(data) % BLOCK)


def archive_end(size: int) -> bytes:
    """What ends an archive of ``size`` bytes of members: two zero blocks, then zeros to a
    whole record (as ``tarfile`` closes one)."""
    tail = 2 * BLOCK
    return b"\0" * (tail + (-(size + tail) % RECORD))
