# ContactWorld on a Ray cluster: one head (the server, its state dir and the Ray head) and
# worker nodes that join it and play the evaluation jobs' chunks (README, "Scale-out on Ray").
#
#   docker build -f docker/Dockerfile --build-arg GIT_COMMIT="$(git rev-parse HEAD)" -t contactworld .
#   docker build -f docker/Dockerfile.ray -t contactworld-ray .
#   printf 'RAY_AUTH_TOKEN=%s\n' "$(openssl rand -hex 32)" > docker/ray.env    # once, kept secret
#   docker compose -f docker/compose.ray.yml up -d --scale worker=4
#
# One host runs it all as written. Across hosts, run the `head` service on one machine and
# the `worker` service on the others with HEAD_ADDRESS=<head's private IP> in docker/ray.env,
# `network_mode: host` on both (Ray nodes must reach each other's ports directly) and the
# same image and ray.env everywhere. Ports, on a private network only (whoever reaches
# Ray's ports can run code on the cluster; the token below is Ray's own check):
#   head:        6379 (GCS: every node and the server connect here), 8265 (dashboard, optional)
#   every node:  6380-6384 (node manager, object manager, runtime env agent, dashboard agent,
#                metrics) and 10002-10999 (worker processes; object transfers between nodes)
#   clients:     5555 on the head only (the ContactWorld protocol; with --auth for a lab)
#
# State: jobs, uploads, results and audit.jsonl live in the `cw-state` volume on the head
# only. Workers need no volume: a job's checkpoint, validated on the head, reaches them as
# bytes through Ray's object store, and episode records come back the same way to be
# appended to the job's folder. To move the head, stop it, copy the volume (or the
# --state-dir folder) to the new head and start it there: unfinished jobs resume from
# their stored episodes; the workers need only the new HEAD_ADDRESS.
name: contactworld-ray

x-node: &node
  image: contactworld-ray
  env_file: ray.env
  environment:
    RAY_AUTH_MODE: token          # every node and the server present RAY_AUTH_TOKEN (ray.env)
    OMP_NUM_THREADS: "1"          # one simulator per worker process
  shm_size: 4gb                   # Ray's object store lives in /dev/shm
  restart: unless-stopped

services:
  head:
    <<: *node
    hostname: head
    # The head gives Ray no CPUs (HEAD_RAY_CPUS=0): its cores are for the interactive
    # sessions, which always run next to the server; raise it on a big head.
    command:
      - bash
      - -c
      - >-
        ray start --head --port=6379 --num-cpus=$${HEAD_RAY_CPUS:-0} --dashboard-host=0.0.0.0
        --node-manager-port=6380 --object-manager-port=6381 --runtime-env-agent-port=6382
        --dashboard-agent-grpc-port=6383 --metrics-export-port=6384
        --min-worker-port=10002 --max-worker-port=10999
        && exec cw-server serve --bind tcp://0.0.0.0:5555 --insecure --state-dir /var/lib/contactworld
        --backend ray --ray-address 127.0.0.1:6379 --job-parallel $${JOB_PARALLEL:-4} --job-threads 1
    ports:
      - "127.0.0.1:5555:5555"     # loopback: --insecure; replace by --auth /keys to open it
      - "127.0.0.1:8265:8265"     # Ray dashboard, for the operator
    volumes:
      - cw-state:/var/lib/contactworld

  worker:
    <<: *node
    depends_on: [head]
    # Each worker node offers its CPUs to Ray; every chunk asks for --job-threads of them.
    command:
      - bash
      - -c
      - >-
        ray start --address=$${HEAD_ADDRESS:-head}:6379
        --node-manager-port=6380 --object-manager-port=6381 --runtime-env-agent-port=6382
        --dashboard-agent-grpc-port=6383 --metrics-export-port=6384
        --min-worker-port=10002 --max-worker-port=10999 --block

volumes:
  cw-state: {}
