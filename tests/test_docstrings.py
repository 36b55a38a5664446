"""The shared parameter descriptions expand to full numpydoc entries."""
import inspect

from piezohybrid import signals
from piezohybrid._docstrings import PARAMS, expand_params, parse_entries
from piezohybrid.analysis import dca


def test_placeholder_line_becomes_entries_in_order_with_its_indent():
    fill = expand_params({"a": ("float", "First [s]."), "b": ("int", "Second,", "two lines.")})

    @fill
    def f():
        """Summary.

        Parameters
        ----------
        {b, a}
        c : str
            Own entry.
        """

    assert inspect.cleandoc(f.__doc__) == inspect.cleandoc("""Summary.

        Parameters
        ----------
        b : int
            Second,
            two lines.
        a : float
            First [s].
        c : str
            Own entry.
        """)


def test_function_without_docstring_is_left_alone():
    def g():
        pass

    assert expand_params({})(g) is g and g.__doc__ is None


def test_no_placeholder_left_in_the_modules_that_use_it():
    for module in (signals, dca):
        for name in module.__all__:
            doc = getattr(module, name).__doc__
            assert "{duration" not in doc and "{c_load" not in doc and "{r_total" not in doc, name
    assert "    dt : float\n        Sampling interval [s].\n" in signals.sine.__doc__
    assert "    k : float\n        Loop gain [V/C].\n" in dca.closed_loop_pole.__doc__


def test_entries_text_is_read_name_by_name():
    table = parse_entries("""
x : float
    First line,
    second line.

y, z : array_like
    Joint entry.
""")
    assert table == {"x": ("float", "First line,", "second line."), "y, z": ("array_like", "Joint entry.")}
    assert PARAMS["r_adc"] == ("float", "ADC input resistance [Ohm]; ``math.inf`` for an ideal ADC.")
