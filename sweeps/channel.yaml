# The acoustic channel of Table 1 (issue 25): the energy claim and the closed-loop bars on a shared
# 1 kbit/s half-duplex medium (TDMA, ~0.35 s delay), under loss, bursts, an outage and
# event-triggered sync, on seeds 1-20 of every scenario. Every point is a normal `dtrepro run`; the
# points of one (scenario, seed) share the first one's flow estimate and topology
# (share_upstream), which only comm changes leave as they are.
#   dtrepro sweep sweeps/channel.yaml --out results    # -> results/sweeps/channel/
# Cases (summary.csv groups):
#   []                               the ideal channel (the paper's reading; no-dt-rejection's bars)
#   acoustic                         Table 1's 10^3 bit/s, 256-bit messages, no loss
#   acoustic + 30 % Bernoulli + 0.5 s  loss per receiver, 0.5 s extra latency
#   acoustic + Gilbert-Elliott       30 % mean loss in bursts of 3 s (p_gb 1/7, p_bg 1/3 per 1 s)
#   acoustic + outage                AUV 2 silent (sends and receives nothing) for 30 s, 40-70 s
#   acoustic + event                 event-triggered sync (0.1 m, heartbeat 10 s, >= 2 s apart)
#   acoustic + T_w 10 s              periodic sync at about the event trigger's mean rate
# The sweep's own bar: the loss / outage acceptance's final swarm error <= 0.1 m (the scenarios'
# 0.05 m bars are judged too, in their own columns).
name: channel
scenarios: [pool, lake, sea]
seeds: {first: 1, count: 20}
cases:
  - []
  - [comm.channel.kind=acoustic]
  - [comm.channel.kind=acoustic, comm.channel.loss.kind=bernoulli, comm.channel.loss.p=0.3,
     comm.channel.extra_delay_s=0.5]
  - [comm.channel.kind=acoustic, comm.channel.loss.kind=gilbert_elliott,
     comm.channel.loss.p_good_to_bad_per_step=0.14285714285714285,
     comm.channel.loss.p_bad_to_good_per_step=0.3333333333333333]
  - [comm.channel.kind=acoustic, "comm.channel.outages=[{auv: 2, t0_s: 40.0, t1_s: 70.0}]"]
  - [comm.channel.kind=acoustic, comm.sync.kind=event]
  - [comm.channel.kind=acoustic, comm.window_T_w_s=10.0]
bars:
  - {metric: "sim/dt:swarm.final_error_max_m", op: "<=", bound: 0.1}
timeout_s: 1800
figures: false   # a point's figures: dtrepro figures POINT_DIR; the sweep's are drawn from points.csv
