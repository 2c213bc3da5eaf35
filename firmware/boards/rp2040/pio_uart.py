# ruff: noqa: F821  (the PIO assembler DSL names are injected by rp2.asm_pio)
# UART on a PIO state machine, for bus ports beyond the two hardware UARTs (a 3-port splitter
# or hub). The programs are the rp2 examples of the MicroPython docs (8N1, LSB first).
# UNTESTED ON HARDWARE.

import rp2
from machine import Pin


@rp2.asm_pio(
    sideset_init=rp2.PIO.OUT_HIGH, out_init=rp2.PIO.OUT_HIGH, out_shiftdir=rp2.PIO.SHIFT_RIGHT
)
def _uart_tx():
    pull().side(1)[7]
    set(x, 7).side(0)[7]
    label("bitloop")
    out(pins, 1)[6]
    jmp(x_dec, "bitloop")


@rp2.asm_pio(in_shiftdir=rp2.PIO.SHIFT_RIGHT)
def _uart_rx():
    label("start")
    wait(0, pin, 0)
    set(x, 7)[10]
    label("bitloop")
    in_(pins, 1)
    jmp(x_dec, "bitloop")[6]
    jmp(pin, "good_stop")
    wait(1, pin, 0)
    jmp("start")
    label("good_stop")
    push(block)


class PioUart:
    """Two state machines (2n: TX, 2n+1: RX) with the machine.UART methods the bus uses."""

    def __init__(self, n, tx, rx, baud):
        freq = 8 * baud
        self._tx = rp2.StateMachine(
            2 * n, _uart_tx, freq=freq, sideset_base=Pin(tx), out_base=Pin(tx)
        )
        rxp = Pin(rx, Pin.IN, Pin.PULL_UP)
        self._rx = rp2.StateMachine(2 * n + 1, _uart_rx, freq=freq, in_base=rxp, jmp_pin=rxp)
        self._tx.active(1)
        self._rx.active(1)

    def write(self, data):
        for b in data:
            self._tx.put(b)
        return len(data)

    def any(self):
        return self._rx.rx_fifo()

    def readinto(self, buf, n=None):
        n = min(len(buf), self._rx.rx_fifo() if n is None else n)
        for i in range(n):
            buf[i] = self._rx.get() >> 24
        return n
