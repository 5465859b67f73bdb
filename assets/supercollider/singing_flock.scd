// isoflow's singing flock in SuperCollider (sketches/singing_flock.py, presets/singing_flock.toml).
//
// 1. Boot the server and evaluate this file (select all, Cmd/Ctrl-Enter) in the SuperCollider IDE;
//    sclang listens on port 57120 (NetAddr.langPort).
// 2. isoflow run --preset singing_flock          (or: isoflow render --preset singing_flock)
//
// What arrives, one bundle per frame (isoflow's [osc.out]):
//   /isoflow/frame            frame time
//   /isoflow/flock/count      n
//   /isoflow/flock/centroid   x y z
//   /isoflow/flock/spread     s        (RMS distance of the birds from their centre)
//   /isoflow/flock/mean_speed v
//   /isoflow/flock/max_speed  v
//   /isoflow/flock/voice      i height speed   (sent by the sketch: height in -1..1)

(
s.waitForBoot {
    var scale = Scale.minorPentatonic, root = 48, nvoices = 4;

    SynthDef(\isoflowVoice, { |out = 0, freq = 220, amp = 0.0, pan = 0|
        var sig = SinOsc.ar(freq.lag(0.15)) + (0.3 * SinOsc.ar(freq.lag(0.15) * 2.01));
        Out.ar(out, Pan2.ar(sig * amp.lag(0.2), pan));
    }).add;

    SynthDef(\isoflowDrone, { |out = 0, cutoff = 400, amp = 0.05|
        var sig = RLPF.ar(PinkNoise.ar, cutoff.lag(0.5).clip(60, 8000), 0.2);
        Out.ar(out, (sig * amp.lag(0.5)) ! 2);
    }).add;

    s.sync;
    ~voices = nvoices.collect { |i| Synth(\isoflowVoice, [\pan, i.linlin(0, nvoices - 1, -0.7, 0.7)]) };
    ~drone = Synth(\isoflowDrone);

    OSCdef(\isoflowVoice, { |msg|
        var i = msg[1].asInteger, height = msg[2], speed = msg[3];
        var degree = height.linlin(-1, 1, 0, 14).round;
        if (i < ~voices.size) {
            ~voices[i].set(\freq, (root + degree.degreeToKey(scale.degrees, 12)).midicps,
                           \amp, speed.linlin(0, 1.5, 0, 0.12));
        };
    }, '/isoflow/flock/voice');

    OSCdef(\isoflowSpread, { |msg|
        ~drone.set(\cutoff, msg[1].linexp(0.1, 2.0, 200, 4000));
    }, '/isoflow/flock/spread');

    OSCdef(\isoflowSpeed, { |msg|
        ~drone.set(\amp, msg[1].linlin(0, 1.5, 0.01, 0.08));
    }, '/isoflow/flock/mean_speed');

    "isoflow: listening on %".format(NetAddr.langPort).postln;
};
)

// Stop: Cmd/Ctrl-period, then OSCdef.freeAll;
