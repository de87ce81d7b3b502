"""cpg.schema, the one frame/recording schema: the stream's JSON keys, the recording CSV headers
(the service's and the experiments'), and the classes that hold a frame, all spelled from it."""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from cpg import schema
from icpg.client import ReferenceFrame
from server.frame import Frame
from server.therapy.report import Recording


def test_the_frame_classes_hold_the_schemas_fields():
    assert tuple(f.name for f in dataclasses.fields(Frame)) == schema.FRAME_KEYS
    assert schema.FRAME_ARRAYS == ("q", "dq", "ddq", "ee", "mq", "mdq")
    client = [f.name for f in dataclasses.fields(ReferenceFrame) if f.name != "gap"]
    assert client == [k for k in schema.FRAME_KEYS if k != "lyapunov"]
    assert tuple(f.name for f in dataclasses.fields(Recording))[1:] == tuple(f.name for f in schema.RECORDING)


def test_a_frame_is_the_same_json_as_ever():
    a = np.array([0.5, -1.0])
    frame = Frame(seq=3, t=1.25, phase=0.5, motion="circle", period=None, q=a, dq=a, ddq=a,
                  ee=np.array([0.1, 0.2, 0.3]), mq=a, mdq=a, status="held", lyapunov=0.0, station="moving")
    assert frame.to_json() == (
        '{"seq":3,"t":1.25,"phase":0.5,"motion":"circle","period":null,"q":[0.5,-1.0],"dq":[0.5,-1.0],'
        '"ddq":[0.5,-1.0],"ee":[0.1,0.2,0.3],"mq":[0.5,-1.0],"mdq":[0.5,-1.0],"status":"held",'
        '"lyapunov":0.0,"station":"moving"}')
    back = ReferenceFrame.from_json(frame.to_json(), previous_seq=2)
    assert back.gap == 1 and back.ee.tolist() == [0.1, 0.2, 0.3] and json.loads(frame.to_json())["period"] is None


def test_the_recording_headers():
    assert schema.header(schema.RECORDING, ["a", "b"]) == [
        "t", "phase", "motion", "period", "q_a", "q_b", "dq_a", "dq_b", "ddq_a", "ddq_b",
        "ee_x", "ee_y", "ee_z", "mq_a", "mq_b", "mdq_a", "mdq_b", "settled", "program", "set",
        "reps"]
    assert schema.header((schema.T, schema.Q, schema.EE), ["1", "2"], sep="") == [
        "t", "q1", "q2", "ee_x", "ee_y", "ee_z"]
    cols = schema.table((schema.T, schema.MOTION, schema.Q), {"t": [0.0, 0.5], "motion": ["a", "b"],
                                                              "q": np.array([[1.0, 2.0], [3.0, 4.0]])},
                        ["1", "2"], sep="", formats={"t": ".3f"})
    assert [(c.name, c.cells()) for c in cols] == [("t", ["0.000", "0.500"]), ("motion", ["a", "b"]),
                                                   ("q1", ["1", "3"]), ("q2", ["2", "4"])]
