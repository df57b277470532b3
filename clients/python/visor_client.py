"""Client for `visor serve-policy`: a trained visor policy inside your own control loop.

Protocol: one JSON object per line each way over TCP (see README, "Your own robot").

    from visor_client import PolicyClient
    with PolicyClient("127.0.0.1", 7878) as pi:
        print(pi.info())                 # arm, state layout, action bound, ...
        dq = pi.act([u, v, d, u_t, v_t, d_t, q1, q2, q3])
        dqs = pi.act_batch([state1, state2])

Only the standard library is needed. The connection uses TCP_NODELAY: a request is one small
write, and Nagle's algorithm would otherwise hold it back for up to 40 ms.
"""

import json
import socket


class PolicyError(RuntimeError):
    """The server refused a request (the message says why); the connection stays usable."""


class PolicyClient:
    def __init__(self, host="127.0.0.1", port=7878, timeout=5.0):
        self.sock = socket.create_connection((host, port), timeout=timeout)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.reader = self.sock.makefile("rb")

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        self.reader.close()
        self.sock.close()

    def request(self, obj):
        """Sends one request object and returns the reply object (raises PolicyError on an error
        reply, ConnectionError if the server closed the connection)."""
        self.sock.sendall(json.dumps(obj, allow_nan=False).encode() + b"\n")
        line = self.reader.readline()
        if not line:
            raise ConnectionError("visor serve-policy closed the connection")
        reply = json.loads(line)
        if "error" in reply:
            raise PolicyError(reply["error"])
        return reply

    def act(self, state):
        """The action (list of n floats, rad per step) for one state [f, f*, q]."""
        return self.request({"state": [float(x) for x in state]})["action"]

    def act_batch(self, states):
        """Actions for several states in one round trip."""
        return self.request({"states": [[float(x) for x in s] for s in states]})["actions"]

    def reset(self):
        """Starts a new episode (servers run with --controller remember the current one)."""
        return self.request({"op": "reset"})

    def info(self):
        """The policy's arm, state layout, dimensions, action bound and training steps."""
        return self.request({"op": "info"})
