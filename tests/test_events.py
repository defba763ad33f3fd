"""The mission's observer (src/swingdamp/events.py): every event reaches each observer that has a
method for it, in the order given; the console prints what the pilot needs."""

from types import SimpleNamespace

from swingdamp.events import Console, Observers
from swingdamp.flights.common import Progress


def test_each_event_reaches_every_observer_that_listens_for_it_in_order():
    heard = []
    a = SimpleNamespace(say=lambda t: heard.append(("a", t)), stage=lambda n: heard.append(("a-stage", n)))
    b = SimpleNamespace(say=lambda t: heard.append(("b", t)), link_lost=lambda r: heard.append(("b-lost", r)))
    events = Observers(a, None, b)
    events.say("hello")
    events.stage("fitting")
    events.link_lost("no LOCAL_POSITION_NED for 0.5 s")
    events.progress(object())  # nobody listens: nothing happens
    assert heard == [("a", "hello"), ("b", "hello"), ("a-stage", "fitting"), ("b-lost", "no LOCAL_POSITION_NED for 0.5 s")]
    assert Observers(Observers(a)).observers[0].observers == [a]  # an observer may be several


def test_the_console_is_quiet_when_asked_but_never_about_a_lost_link(capsys):
    p = Progress("damping LQR", 1, 2, 12.0, (1.0, 0.0), (0.5, 0.0), (2.0, 0.0), "OFFBOARD")
    Console(quiet=True).say("fitted")
    Console(quiet=True).progress(p)
    Console(quiet=True).link_lost("no HEARTBEAT for 1.2 s")
    out = capsys.readouterr()
    assert out.out == "" and out.err == "swingdamp: LINK LOST: no HEARTBEAT for 1.2 s; stopped commanding, asked for Hold\n"
    Console().say("fitted")
    Console().progress(p)
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "swingdamp: fitted" and out[1].startswith("[damping LQR] t=  12.0 s  step  1/2")
