"""Resolved parameters of a config, with units, for ``piezorun check``."""

from __future__ import annotations

from ..config import Config
from ..plant.mechanics import resonance
from ..plant.parameters import StageParams, operating_kq


def resolved(cfg: Config) -> list[tuple[str, float, str]]:
    """(name, value, unit) rows: SI parameters and the quantities derived from them."""
    p = StageParams.from_config(cfg)
    a, b, c = p.abc
    r = cfg.reference
    kq, um, uM = operating_kq(p, r.offset - r.amplitude, r.offset + r.amplitude)
    f_n, zeta = resonance(p.a0bar, p.a1)
    dac, adc = cfg.daq.dac, cfg.daq.adc
    rows = [
        ("b0", p.b0, "m/(s^2 V)"), ("b0bar", p.b0bar, "m/(s^2 C)"), ("a0", p.a0, "1/s^2"),
        ("a0bar", p.a0bar, "1/s^2"), ("a1", p.a1, "1/s"), ("Ca", p.Ca, "F"), ("Ka", p.Ka, "C/m"),
        ("a0bar from (7)", p.a0bar_from_7, "1/s^2"), ("b0bar from (7)", p.b0bar_from_7, "m/(s^2 C)"),
        ("alpha", p.alpha, "1/V"), ("beta", p.beta, "C/V"), ("gamma", p.gamma, "C/V^2"),
        ("a (16)", a, "1/V"), ("b (16)", b, "C/V"), ("c (16)", c, "C/V"), ("b/a", b / a, "C"),
        ("K_q (19) on the reference's loop", kq, "C/V"),
        ("loop voltage u_min", um, "V"), ("loop voltage u_max", uM, "V"),
        ("C_a + K_a G(0) (17)", p.charge_gain_linear, "C/V"),
        ("static gain (5) b0/a0", p.b0 / p.a0, "m/V"),
        ("static gain (6)+(15) b0bar K_q/a0bar", p.static_gain(kq), "m/V"),
        ("resonance frequency", f_n, "Hz"), ("damping ratio", zeta, "-"),
        ("reduced pole a0bar' = sqrt(a0bar)", p.a0bar_prime, "1/s"),
        ("DAC LSB", dac.lsb, "V"), ("ADC LSB", adc.lsb, "V"),
        ("interferometer LSB", adc.lsb * abs(cfg.sensors.interferometer.gain), "m"),
        ("current LSB", adc.lsb * abs(cfg.sensors.current.gain), "A"),
        ("actuator voltage LSB", dac.lsb * cfg.amplifier.gain, "V"),
        ("sample rate", cfg.daq.sample_rate_hz, "Hz"),
        ("plant step", 1.0 / (cfg.daq.sample_rate_hz * cfg.daq.substeps), "s"),
    ]
    return rows


def calibrations(toml_text: str) -> list[tuple[str, str]]:
    """The config's declared calibrations: (``section.key``, why) for each ``# CALIBRATION`` comment,
    from the TOML text. A tag is the comment block starting with ``# CALIBRATION`` (its following comment
    lines continue it) and belongs to the next key; on a key's own line it belongs to that key; a block
    that no key follows (a blank line or a section first) is a code constant, listed as ``(code)``."""
    import re

    out: list[tuple[str, str]] = []
    section, pending = "", None

    def flush(key: str) -> None:
        nonlocal pending
        if pending is not None:
            out.append((key, " ".join(pending)))
            pending = None

    for line in toml_text.splitlines():
        s = line.strip()
        head = re.match(r"\[([^\]]+)\]", s)
        key = re.match(r"([A-Za-z_0-9\"\.]+)\s*=", s)
        if s.startswith("#"):
            body = s.lstrip("#").strip()
            if body.startswith("CALIBRATION"):
                flush("(code)")
                pending = [re.sub(r"^CALIBRATION:?\s*", "", body)]
            elif pending is not None:
                pending.append(body)
        elif head:
            flush("(code)")
            section = head.group(1).strip()
        elif key:
            name = f"{section}.{key.group(1)}" if section else key.group(1)
            flush(name)
            inline = re.search(r"#\s*CALIBRATION:?\s*(.*)$", s)
            if inline:
                out.append((name, inline.group(1)))
        elif not s:
            flush("(code)")
    flush("(code)")
    return out
