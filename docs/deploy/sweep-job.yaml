# One shard of a payload-mpc sweep per pod of a Kubernetes Indexed Job (docs/deploy.md,
# "Sweeps on many machines"). The sweep file comes from a ConfigMap; each pod writes its
# shard to a shared volume, which `payload-mpc merge` then reads.
#   kubectl create configmap payload-mpc-sweep --from-file=sweep.json
#   kubectl apply -f docs/deploy/sweep-job.yaml
apiVersion: batch/v1
kind: Job
metadata:
  name: payload-mpc-sweep
spec:
  completionMode: Indexed
  # Shards: keep completions and SHARDS equal.
  completions: 16
  parallelism: 16
  backoffLimitPerIndex: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: shard
          image: payload-mpc:latest
          env:
            - name: SHARDS
              value: "16"
          command: ["/bin/sh", "-c"]
          # JOB_COMPLETION_INDEX is set by Kubernetes for an Indexed Job: 0 .. completions-1.
          args:
            - >-
              exec payload-mpc sweep /sweep/sweep.json
              --shard "$JOB_COMPLETION_INDEX/$SHARDS"
              --output "/results/shard-$JOB_COMPLETION_INDEX.ndjson"
          resources:
            requests:
              cpu: "4"
              memory: 2Gi
          volumeMounts:
            - name: sweep
              mountPath: /sweep
              readOnly: true
            - name: results
              mountPath: /results
      volumes:
        - name: sweep
          configMap:
            name: payload-mpc-sweep
        - name: results
          persistentVolumeClaim:
            claimName: payload-mpc-results
