#!/usr/bin/env python3
"""Crash soak: 8 short jobs on 2 workers, 6 SIGKILLs of the server 1.2 s apart with restarts on
the same data folder (lease 5 s); prints the final job states and attempts. Usage:
    python3 scripts/kill-soak.py [path/to/ivnn] [iterations per job (400)] [kills (6)] [max attempts (3)] [checkpoint seconds (10)]
"""
import subprocess, json, time, http.client, os, signal
import sys, shutil, tempfile
BIN=sys.argv[1] if len(sys.argv) > 1 else "target/release/ivnn"; ITERS=int(sys.argv[2]) if len(sys.argv) > 2 else 400; KILLS=int(sys.argv[3]) if len(sys.argv) > 3 else 6; ATTEMPTS=sys.argv[4] if len(sys.argv) > 4 else "3"; CKPT=sys.argv[5] if len(sys.argv) > 5 else "10"; D=tempfile.mkdtemp(prefix="ivnn-killsoak-")
def start():
    p=subprocess.Popen([BIN,"--bind","127.0.0.1:0","--data-dir",D,"--workers","2","--lease-seconds","5","--max-attempts",ATTEMPTS,"--checkpoint-seconds",CKPT],stdout=subprocess.PIPE,stderr=subprocess.DEVNULL,text=True)
    line=p.stdout.readline(); port=int(line.strip().rsplit(":",1)[1]); return p,port
def req(port,m,path,body=None):
    c=http.client.HTTPConnection("127.0.0.1",port,timeout=30)
    c.request(m,path,json.dumps(body) if body is not None else None,{"content-type":"application/json"})
    r=c.getresponse(); return r.status, json.loads(r.read() or b"null")
p,port=start()
st,ds=req(port,"POST","/v1/simulations",{"reference":{"segments":[{"dwell":0.2},{"move":0.05},{"dwell":0.2}]},"disturbance":{"sigma":0.002}})
jobs=[]
for i in range(8):
    st,j=req(port,"POST","/v1/jobs",{"dataset_id":ds["id"],"criterion":"ls" if i%2 else "iv","init":{"kind":"random","seed":i},"optimizer":{"max_iterations":ITERS,"ftol":0,"xtol":0,"gtol":0}})
    assert st==202,(st,j); jobs.append(j["id"])
kills=0
for k in range(KILLS):
    time.sleep(1.2); os.kill(p.pid, signal.SIGKILL); p.wait(); kills+=1
    p,port=start()
t=time.time()
while True:
    st,lst=req(port,"GET","/v1/jobs?limit=100")
    s=[j["status"] for j in lst["items"]]
    if all(x in("succeeded","failed","cancelled") for x in s) or time.time()-t>300: break
    time.sleep(0.5)
print("kills",kills,"restarts",kills,"statuses",{x:s.count(x) for x in set(s)},"attempts",[j["attempt"] for j in lst["items"]])
st,m=req(port,"GET","/v1/datasets?limit=100"); print("datasets",len(m["items"]))
p.send_signal(signal.SIGTERM); p.wait(); print("sigterm exit", p.returncode)
shutil.rmtree(D, ignore_errors=True)
