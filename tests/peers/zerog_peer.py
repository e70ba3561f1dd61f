#!/usr/bin/python3
"""A misbehaving peer of zerog-learner (protos/distributed.proto), written with pyzmq alone: the protobuf
messages it needs are hand-encoded, so it depends on nothing of zerog's.

  zerog_peer.py silent ENDPOINT ID      Hello, then heartbeats that claim every assigned episode is queued,
                                        and never a Trajectory (a stuck worker)
  zerog_peer.py idle ENDPOINT ID        the same, but its heartbeats say honestly that it holds nothing
                                        (a worker that dropped its episodes without telling)
  zerog_peer.py bounds ENDPOINT ID STEPS OVERSIZE_BYTES [CASE]
                                        sends one message past each bound (or only CASE's: long-id, long-host,
                                        too-many-workers, too-many-steps, oversized, garbage), prints what the
                                        learner answered ("CASE REASON DETAIL"), then a Decline of 2^64 - 1
                                        episodes (the bound on counts), then behaves like idle

Every mode runs until the learner's Shutdown and then prints "assigned N episodes".
"""
import struct
import sys
import time

import zmq

PROTOCOL_V1 = 1
REJECT_REASONS = {0: "REJECT_UNSPECIFIED", 1: "MALFORMED", 2: "WRONG_PROTOCOL_VERSION", 3: "OVERSIZED",
                  4: "UNKNOWN_PEER", 5: "INVALID_TRAJECTORY", 6: "OUT_OF_BOUNDS"}


# --- protobuf wire format -----------------------------------------------------------------------------
def varint(n):
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def field_varint(number, value):
    return varint(number << 3) + varint(value)


def field_bytes(number, data):
    return varint((number << 3) | 2) + varint(len(data)) + data


def packed_floats(number, values):
    return field_bytes(number, struct.pack("<%df" % len(values), *values))


def envelope(body_number, body):
    return field_varint(1, PROTOCOL_V1) + field_bytes(body_number, body)


def parse(data):
    """{field number: [values]}: varints as ints, length-delimited fields as bytes."""
    fields, i = {}, 0
    while i < len(data):
        key, i = read_varint(data, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = read_varint(data, i)
        elif wire == 2:
            n, i = read_varint(data, i)
            value, i = data[i:i + n], i + n
        elif wire == 1:
            value, i = data[i:i + 8], i + 8
        elif wire == 5:
            value, i = data[i:i + 4], i + 4
        else:
            raise ValueError("wire type %d" % wire)
        fields.setdefault(number, []).append(value)
    return fields


def read_varint(data, i):
    shift = value = 0
    while True:
        b = data[i]
        i += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return value, i


def first(fields, number, default=0):
    return fields.get(number, [default])[0]


# --- messages -----------------------------------------------------------------------------------------
def hello(worker_id, host="peer-host"):
    return envelope(2, field_bytes(1, worker_id.encode()) + field_bytes(2, host.encode()) + field_varint(3, 1))


def heartbeat(version, queued, assignments_received):
    return envelope(7, field_varint(1, version) + field_varint(2, queued) + field_varint(3, assignments_received))


def trajectory(version, episode, steps):
    body = (field_varint(1, version) + field_varint(3, episode) + packed_floats(4, [0.0] * (7 * steps)) +
            packed_floats(5, [0.0] * (3 * steps)) + packed_floats(6, [0.0] * steps) +
            packed_floats(7, [0.0] * steps) + field_varint(9, 1) + packed_floats(10, [0.0] * 7))
    return envelope(4, body)


def decline(version, first_episode, count, reason):
    return envelope(10, field_varint(1, version) + field_varint(2, first_episode) + field_varint(3, count) +
                    field_bytes(4, reason.encode()))


def body_of(message):
    env = parse(message)
    for number in (3, 5, 6, 7, 8, 9):
        if number in env:
            return number, parse(env[number][0])
    return None, {}


def socket(context, endpoint, worker_id):
    s = context.socket(zmq.DEALER)
    s.setsockopt(zmq.ROUTING_ID, worker_id.encode())
    s.setsockopt(zmq.LINGER, 0)
    s.connect(endpoint)
    return s


class Seen:
    """What the learner has sent this peer since its Welcome (for honest heartbeats)."""
    version = 0
    assignments = 0
    episodes = 0


def receive(s, timeout_s, seen=None):
    """The next (body number, fields), or (None, {}) after timeout_s."""
    if not s.poll(int(timeout_s * 1000)):
        return None, {}
    number, fields = body_of(s.recv())
    if seen is not None:
        if number == 3:
            seen.version = first(parse(first(fields, 3, b"")), 12)  # Welcome.policy.policy_version
            seen.assignments = seen.episodes = 0
        elif number == 5:
            seen.version = first(parse(first(fields, 1, b"")), 12)  # PolicyUpdate.policy.policy_version
        elif number == 6:
            seen.assignments += 1
            seen.episodes += first(fields, 3)
    return number, fields


def await_body(s, wanted, timeout_s=20, seen=None):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        number, fields = receive(s, deadline - time.monotonic(), seen)
        if number in wanted:
            return number, fields
    return None, {}


def stay_silent(endpoint, worker_id, honest):
    context = zmq.Context()
    s = socket(context, endpoint, worker_id)
    seen = Seen()
    s.send(hello(worker_id))
    if await_body(s, {3}, seen=seen)[0] != 3:
        print("no Welcome", flush=True)
        return 1
    print("welcomed", flush=True)
    return serve(s, seen, honest)


def serve(s, seen, honest):
    """Heartbeats until the learner's Shutdown, never a Trajectory."""
    last_beat = 0.0
    while True:
        number, fields = receive(s, 0.05, seen)
        if number == 8:
            print("assigned %d episodes in %d assignments" % (seen.episodes, seen.assignments), flush=True)
            return 0
        if time.monotonic() - last_beat >= 0.2:
            if honest:
                s.send(heartbeat(seen.version, 0, seen.assignments))
            else:
                s.send(heartbeat(seen.version, seen.episodes, 0))
            last_beat = time.monotonic()


BOUND_CASES = ("long-id", "long-host", "too-many-workers", "too-many-steps", "oversized", "garbage")


def bounds(endpoint, worker_id, steps, oversize, only=None):
    if only is not None and only not in BOUND_CASES:
        print("unknown case %r, expected one of %s" % (only, ", ".join(BOUND_CASES)), file=sys.stderr)
        return 2
    context = zmq.Context()
    s = socket(context, endpoint, worker_id)

    seen = Seen()

    def wanted(case):
        return only is None or only == case

    def answer(case, message):
        if not wanted(case):
            return
        s.send(message)
        number, fields = await_body(s, {9}, 10, seen)
        if number != 9:
            print("%s NO_REJECT" % case, flush=True)
        else:
            print("%s %s %s" % (case, REJECT_REASONS.get(first(fields, 1), "?"), first(fields, 2, b"").decode()),
                  flush=True)

    answer("long-id", hello("x" * 300))
    answer("long-host", hello(worker_id, "h" * 1000))
    s.send(hello(worker_id))
    if await_body(s, {3}, seen=seen)[0] != 3:
        print("no Welcome", flush=True)
        return 1
    number, fields = await_body(s, {6}, seen=seen)
    if number != 6:
        print("no Assignment", flush=True)
        return 1
    version, episode = first(fields, 1), first(fields, 2)
    if wanted("too-many-workers"):  # one more worker than --max-workers allows
        extra = socket(context, endpoint, worker_id + "-extra")
        extra.send(hello(worker_id + "-extra"))
        number, fields = await_body(extra, {3, 9}, 10)
        print("too-many-workers %s %s" % (REJECT_REASONS.get(first(fields, 1), "?") if number == 9 else "NO_REJECT",
                                          first(fields, 2, b"").decode()), flush=True)
        extra.close()
    answer("too-many-steps", trajectory(version, episode, steps))
    answer("oversized", envelope(2, field_bytes(1, b"y" * oversize)))
    answer("garbage", b"\xff\xff\xff garbage")
    # Last, a Decline of 2^64 - 1 episodes: the learner intersects it with what this peer owes (never expands
    # it) and re-runs those elsewhere; until then the batch needs this peer, so the run is still on.
    s.send(decline(version, 0, 2**64 - 1, "absurd count"))
    print("done", flush=True)
    return serve(s, seen, honest=True)  # then an idle peer that says so: its later episodes run elsewhere


def main(argv):
    mode = argv[1]
    if mode in ("silent", "idle"):
        return stay_silent(argv[2], argv[3], honest=(mode == "idle"))
    if mode == "bounds":
        return bounds(argv[2], argv[3], int(argv[4]), int(argv[5]), argv[6] if len(argv) > 6 else None)
    print(__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv))
