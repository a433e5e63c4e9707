"""``pidrone doctor``'s losses without a bus: what ``Traffic`` hears is counted per key from
``header.seq``, shown in the table's ``lost`` column and named in the advice."""

from __future__ import annotations

import io

from rich.console import Console

from pidrone.interfaces import Keys, encode, imu_t, range_t
from pidrone.services.tools.doctor import Traffic, report

KEYS = Keys("unit")


def heard(traffic: Traffic, key: str, seqs: list[int]) -> None:
    msg = range_t() if key == KEYS.range else imu_t()
    for seq in seqs:
        msg.header.seq = seq
        traffic.add(key, encode(msg))


def cells(table: object) -> dict[str, list[str]]:
    """The table's rows by key: the text of each cell."""
    out = io.StringIO()
    Console(width=200, file=out).print(table)
    rows = [line.split("│")[1:-1] for line in out.getvalue().splitlines()]
    return {row[0].strip(): [c.strip() for c in row] for row in rows if row}


def test_the_doctor_shows_each_keys_losses() -> None:
    traffic = Traffic()
    heard(traffic, KEYS.imu, [*range(0, 10), *range(12, 20)])  # 10 and 11 lost
    heard(traffic, KEYS.range, [*range(50, 60), *range(0, 5)])  # a publisher started over
    traffic.add(KEYS.range, b"not a message")
    table, advice = report([KEYS.alive("ukf2d")], traffic, 2.0)
    rows = cells(table)
    assert set(rows) == {KEYS.imu, KEYS.range}
    assert (rows[KEYS.imu][1], rows[KEYS.imu][-1]) == ("18", "2"), rows[KEYS.imu]
    assert (rows[KEYS.range][1], rows[KEYS.range][-1]) == ("16", "0"), rows[KEYS.range]
    assert advice == [
        f"lost 2 of 20 on {KEYS.imu} while listening: is the link or the publisher's CPU "
        f"saturated? `pidrone hz {KEYS.imu}`"
    ]


def test_a_doctor_that_hears_no_loss_gives_no_loss_advice() -> None:
    traffic = Traffic()
    heard(traffic, KEYS.imu, list(range(30)))
    heard(traffic, KEYS.range, list(range(30)))
    _, advice = report([KEYS.alive("ukf2d")], traffic, 2.0)
    assert advice == []
