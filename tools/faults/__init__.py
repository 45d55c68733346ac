"""Fault injection: one grammar (`grammar`), its parser, one injector, one hardware interface.

    from canbench.tools.faults import apply_faults, parse_fault, FaultInjector

A spec names a fault kind, a target (a wire, node or sensor the scenario declares in
`fault_targets()`) and options: `parse_fault` checks the text alone, `FaultInjector.inject`
resolves the target and schedules the fault on the kernel. Every fault acts where hardware
fails, through `canbench.plant.faultable.Faultable`. The grammar, with examples, is in
docs/FAULTS.md and `canbench run --help`, both generated from the table in `grammar.py`.
"""

from canbench.tools.faults.injector import FaultEvent, FaultInjector, apply_faults
from canbench.tools.faults.parser import FaultSpec, FaultSpecError, parse_fault, parse_faults
from canbench.tools.faults.pin_lead import AdcLead, DecoderLead
from canbench.tools.faults.reference import help_text

FAULT_SPEC_HELP = help_text()

__all__ = [
    "FAULT_SPEC_HELP",
    "AdcLead",
    "DecoderLead",
    "FaultEvent",
    "FaultInjector",
    "FaultSpec",
    "FaultSpecError",
    "apply_faults",
    "parse_fault",
    "parse_faults",
]
