# The channel figures (issue 25): energy against final swarm error for periodic sync at two windows
# T_w and event-triggered sync at two thresholds, on the ideal and the acoustic channel,
# and the loss sweep (Bernoulli 0, 10, 20, 30, 50 % per receiver, no extra delay), on seeds 1-3 of
# every scenario (the bands are over three seeds; the acceptance's counts are sweeps/channel.yaml's).
#   dtrepro sweep sweeps/channel-figures.yaml --out results
#   -> results/sweeps/channel-figures/fig_channel_energy_<scenario>.png, fig_channel_loss_<...>.png
name: channel-figures
scenarios: [pool, lake, sea]
seeds: {first: 1, count: 3}
cases:
  - []
  - [comm.channel.kind=acoustic]
  - [comm.channel.kind=acoustic, comm.channel.loss.kind=bernoulli, comm.channel.loss.p=0.1]
  - [comm.channel.kind=acoustic, comm.channel.loss.kind=bernoulli, comm.channel.loss.p=0.2]
  - [comm.channel.kind=acoustic, comm.channel.loss.kind=bernoulli, comm.channel.loss.p=0.3]
  - [comm.channel.kind=acoustic, comm.channel.loss.kind=bernoulli, comm.channel.loss.p=0.5]
  - [comm.channel.kind=acoustic, comm.window_T_w_s=2.5]
  - [comm.channel.kind=acoustic, comm.sync.kind=event, comm.sync.threshold_m=0.05]
  - [comm.channel.kind=acoustic, comm.sync.kind=event, comm.sync.threshold_m=0.4]
timeout_s: 1800
figures: false   # the sweep figures are drawn from points.csv; a point's own: dtrepro figures
